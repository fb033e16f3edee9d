"""The cases ``auto`` is tuned and reported on (tools/tune/auto.py).

* the built-in scenarios S1–S7 (S5, S6 also with the host's hysteresis compensation) at 12, 14 and
  16 bits and with ideal sensing: :func:`paper_cases`;
* a randomised validation set (:func:`validation_set`): multisine, square and line hands,
  off-centre starts, walls, spheres (outside and inside), viscous fields and desired-force
  profiles at random places, 12/14/16-bit encoders and ideal sensing, brakes with and without
  hysteresis. The configuration is chosen on it (seed 2027) and checked on another seed (9091)
  that the tuning never saw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estimator.scenario import Hand, Scenario, paper_scenarios
from estimator.scene_spec import parse_surface
from estimator.sensing import Sensing
from estimator.waveforms import Axis, Multisine, Profile3, RampIn, Sine, Square, Step


@dataclass(frozen=True)
class Case:
    name: str
    scenario: Scenario
    bits: int | None  # encoder bits; None: ideal sensing (true θ, θ̇; the joint-state rules get 24 bits)
    compensated: bool = False
    meta: dict = field(default_factory=dict, compare=False)

    @property
    def sensing(self) -> Sensing:
        return Sensing() if self.bits is None else Sensing("encoder_kalman", self.bits)


def paper_cases(bits: int | None) -> list[Case]:
    """The built-in S1–S7 at ``bits`` (None: ideal), S5 and S6 also compensated ("S5c")."""
    tag = "ideal" if bits is None else f"{bits}b"
    out = []
    for sid, scn in paper_scenarios().items():
        out.append(Case(f"S{sid} {tag}", scn, bits))
        if scn.hysteresis:
            out.append(Case(f"S{sid}c {tag}", scn, bits, compensated=True))
    return out


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _axis_terms(rng, kind: str) -> tuple[list, float]:
    """Waveforms of one axis of the hand's profile and their amplitude [N]."""
    if kind == "square":  # steady forces that reverse (free motion stays bounded, as in S1)
        amp = float(rng.uniform(0.15, 1.0))
        return [Square(amp, float(rng.uniform(0.5, 3.0)), phase=float(rng.uniform(0, 2 * math.pi)))], amp
    # smooth, fast enough that the net force on the handle is not ~0 (S2-like)
    amp = float(rng.uniform(1.0, 10.0))
    k = int(rng.integers(2, 4))
    a = rng.dirichlet(np.ones(k)) * amp
    f = rng.uniform(1.5, 5.0, size=k)
    p = rng.uniform(0, 2 * math.pi, size=k)
    return [Multisine(tuple(map(float, a)), tuple(map(float, f)), tuple(map(float, p)))], amp


def _surface(rng, kind: str, x0: np.ndarray, terms: dict) -> dict:
    """A wall or sphere a few mm from the start; the hand pushes into it, then pulls away."""
    n = _unit(rng)
    gap = float(rng.uniform(0.002, 0.008))
    push = float(rng.uniform(0.5, 3.0))
    t_on, t_off = float(rng.uniform(0.2, 1.0)), float(rng.uniform(1.8, 2.8))
    for k, ax in enumerate("xyz"):
        terms[ax] += [RampIn(-push * n[k], float(rng.uniform(0.01, 0.3)), start=t_on),
                      Step(push * 1.5 * n[k], t_off)]
    damp = float(rng.uniform(0.0, 5.0))
    if kind == "wall":
        return parse_surface({"point": list(x0 - gap * n), "normal": list(n), "damping": damp}, "wall")
    R = float(rng.uniform(0.01, 0.03))
    if rng.uniform() < 0.5:  # a ball the hand pushes against
        return parse_surface({"center": list(x0 - (gap + R) * n), "radius": R, "damping": damp}, "sphere")
    # a cavity whose shell the hand pushes out against
    return parse_surface({"center": list(x0 + (gap - R) * n), "radius": R, "inside": True,
                          "damping": damp}, "sphere")


def random_case(rng, i: int) -> Case:
    """One randomised case (module docstring); every draw comes from ``rng``."""
    b = int(rng.choice((12, 14, 16, 24), p=(0.28, 0.28, 0.28, 0.16)))
    bits = None if b == 24 else b
    start = (float(rng.uniform(-0.015, 0.015)), float(rng.uniform(-0.015, 0.015)),
             float(rng.uniform(0.098, 0.122)))
    hand_kind = str(rng.choice(("line", "square", "multisine", "mixed")))
    scene_kind = str(rng.choice(("none", "none", "profile", "wall", "sphere", "viscous")))
    terms: dict[str, list] = {ax: [] for ax in "xyz"}
    big_smooth = 0.0
    if hand_kind == "line":  # a steady push back and forth along one direction (S1, S3 are such)
        d = _unit(rng)
        amp, f = float(rng.uniform(0.2, 1.0)), float(rng.uniform(0.5, 3.0))
        ph = float(rng.uniform(0, 2 * math.pi))
        for k, ax in enumerate("xyz"):
            terms[ax].append(Square(amp * float(d[k]), f, phase=ph))
    else:
        for ax in "xyz":
            kind = hand_kind if hand_kind != "mixed" else str(rng.choice(("square", "multisine")))
            if rng.uniform() < 0.25 and ax != "z":
                continue  # some axes carry nothing
            w, amp = _axis_terms(rng, kind)
            terms[ax] += w
            if kind == "multisine":
                big_smooth = max(big_smooth, amp)
    # the hand's spring keeps smooth forces inside the workspace (S2: 400 N/m for 10 N)
    stiffness = float(rng.uniform(0.0, 40.0)) if big_smooth == 0.0 else float(
        max(rng.uniform(200.0, 600.0), big_smooth / 0.025))
    damping = float(rng.uniform(0.0, 1.0) if big_smooth == 0.0 else rng.uniform(1.0, 3.0))
    scene, desired = None, Profile3()
    if scene_kind in ("wall", "sphere"):
        scene = _surface(rng, scene_kind, np.array(start), terms)
    elif scene_kind == "viscous":
        scene = parse_surface({"b": float(rng.uniform(1.0, 10.0))}, "viscous")
    elif scene_kind == "profile":  # a desired force of time, as S3-S6: light (S3) or strong (S4)
        top = 0.3 if rng.uniform() < 0.5 else 3.0
        desired = Profile3(**{ax: Axis((Sine(float(rng.uniform(0.02, top)), float(rng.uniform(0.2, 1.5)),
                                             phase=float(rng.uniform(0, 2 * math.pi))),)) for ax in "xyz"})
    controlled = scene is not None or not desired.is_zero
    hyst = bool(rng.uniform() < 0.3) and controlled
    comp = bool(hyst and rng.uniform() < 0.6)
    force = Profile3(**{ax: Axis(tuple(v)) for ax, v in terms.items()})
    scn = Scenario(id=f"v{i}", name=f"val {i}", duration=3.0, force=force, start=start, desired=desired,
                   hand=Hand(stiffness, damping), hysteresis=hyst, scene=scene)
    meta = {"bits": bits, "hand": hand_kind, "scene": scene_kind, "hysteresis": hyst,
            "compensated": comp, "stiffness": round(stiffness, 1)}
    tag = "ideal" if bits is None else f"{bits}b"
    return Case(f"v{i} {hand_kind}/{scene_kind}/{tag}{'/hyst' if hyst else ''}{'c' if comp else ''}",
                scn, bits, compensated=comp, meta=meta)


def validation_set(n: int = 72, seed: int = 2027) -> list[Case]:
    rng = np.random.default_rng(seed)
    return [random_case(rng, i) for i in range(n)]


def case_set(name: str) -> list[Case]:
    """``val`` (tuning), ``test`` (unseen, another seed), ``paper`` (all resolutions) or
    ``paper14`` / ``paper12`` / ``paper16`` / ``paperideal``."""
    if name == "val":
        return validation_set()
    if name == "test":
        return validation_set(30, seed=9091)
    if name == "paper":
        return [c for b in (12, 14, 16, None) for c in paper_cases(b)]
    if name.startswith("paper"):
        b = name[5:]
        return paper_cases(None if b == "ideal" else int(b))
    raise ValueError(f"unknown case set {name!r}")
