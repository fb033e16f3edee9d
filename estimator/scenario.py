"""Scenarios as data: one registry for the report, the HIL tests and the daemon's scenes.

A scenario file is TOML with one ``[[scenario]]`` table per scenario::

    [[scenario]]
    id = "my-test"                 # int or string, unique in the file
    name = "Free motion, square Z"
    duration = 3.0                 # [s]
    start = [0.0, 0.0, 0.110]      # start position [m]
    force.z = [{ type = "square", amplitude = 0.4, frequency = 1.0 }]   # operator profile [N]
    desired.z = [{ type = "sine", amplitude = 0.1, frequency = 1.0 }]   # desired force [N]
    # or, instead of a desired force of time, a scene (the daemon's vocabulary, estimator.scene_spec):
    # scene = { type = "wall", point = [0.0, 0.0, 0.100], normal = [0.0, 0.0, 1.0] }
    hand = { stiffness = 400.0, damping = 2.0 }   # hand impedance to `rest` (default: start)
    observer = { ndo_gain = 0.02, ndo_best_gain = 0.4, momentum_gain = 5000.0 }
    hysteresis = false
    plant = { inertia = "+15%", damping = { c_d = 0.008 } }   # the emulated truth ≠ the host's model

Waveform types: sine (amplitude, frequency, phase, offset), square (same), multisine
(amplitudes, frequencies, phases), step (amplitude, time), ramp-in (amplitude, duration, start).
``plant`` gives the emulated device (the truth) other parameters than the host's model, with the
device file's keys, absolute or relative (``estimator/device_file.py``). The paper's six scenarios
are the built-in file ``paper_scenarios.toml`` in this format.
Every unknown key or bad value raises ``ScenarioError`` naming the key.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from .device_file import DeviceFileError, PlantSpec, plant_spec
from .scene_spec import SURFACE_KEYS, SceneError, build_surface, parse_surface
from .waveforms import KINDS, Axis, Profile3


class ScenarioError(ValueError):
    """A scenario file or entry is invalid; the message names the key."""


@dataclass(frozen=True)
class ObserverGains:
    ndo_gain: float = 0.02  # c [kg·m²/s], paper-like
    ndo_best_gain: float = 0.4  # c [kg·m²/s]
    momentum_gain: float = 5000.0  # K [1/s]


@dataclass(frozen=True)
class Hand:
    stiffness: float = 0.0  # [N/m]
    damping: float = 0.0  # [N·s/m]
    rest: tuple[float, float, float] | None = None  # [m]; None: the start position


@dataclass(frozen=True)
class PaperRow:
    mean_direction_error_deg: float
    max_direction_error_deg: float
    mean_magnitude_error_pct: float


@dataclass(frozen=True)
class Scenario:
    id: int | str
    name: str
    duration: float
    force: Profile3
    start: tuple[float, float, float] = (0.0, 0.0, 0.110)
    desired: Profile3 = Profile3()
    hand: Hand = Hand()
    observer: ObserverGains = ObserverGains()
    hysteresis: bool = False
    gravity: bool = False
    dt: float = 1e-3  # sample period [s]
    plant_substeps: int = 1  # RK4 steps per sample
    edge_window: float = 0.02  # [s] samples this long after a force edge are "edge" samples
    paper: PaperRow | None = None
    notes: str = ""
    #: a scene instead of a desired-force profile: a checked estimator.scene_spec dict (wall, sphere,
    #: viscous), None for the profile (or free motion)
    scene: dict | None = None
    extra: dict = field(default_factory=dict)
    plant: PlantSpec | None = None  # the truth's parameters, if not the host's (device_file.py)

    def with_(self, **kw: Any) -> Scenario:
        return dataclasses.replace(self, **kw)

    @property
    def controlled(self) -> bool:
        """Does the host run the force-approximation controller (a desired force or a scene)?"""
        return self.scene is not None or not self.desired.is_zero

    def make_scene(self):
        """The scene callable for ControlStep (None: the desired profile is passed per step)."""
        return None if self.scene is None else build_surface(self.scene)


_TOP = {
    "id", "name", "duration", "start", "force", "desired", "hand", "observer", "hysteresis",
    "gravity", "dt", "plant_substeps", "edge_window", "paper", "notes", "scene", "plant",
}
_WAVE_KEYS = {
    "sine": {"amplitude", "frequency", "phase", "offset"},
    "square": {"amplitude", "frequency", "phase", "offset"},
    "multisine": {"amplitudes", "frequencies", "phases"},
    "step": {"amplitude", "time"},
    "ramp-in": {"amplitude", "duration", "start"},
}
_WAVE_REQUIRED = {
    "sine": {"amplitude", "frequency"},
    "square": {"amplitude", "frequency"},
    "multisine": {"amplitudes", "frequencies"},
    "step": {"amplitude"},
    "ramp-in": {"amplitude", "duration"},
}


def _num(v: Any, key: str, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ScenarioError(f"key '{key}': expected a number, got {v!r}")
    v = float(v)
    if positive and not v > 0:
        raise ScenarioError(f"key '{key}': expected a number > 0, got {v!r}")
    if nonneg and v < 0:
        raise ScenarioError(f"key '{key}': expected a number ≥ 0, got {v!r}")
    return v


def _vec3(v: Any, key: str) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise ScenarioError(f"key '{key}': expected a list of 3 numbers [m], got {v!r}")
    return tuple(_num(e, f"{key}[{i}]") for i, e in enumerate(v))  # type: ignore[return-value]


def _table(v: Any, key: str, allowed: set[str]) -> dict:
    if not isinstance(v, dict):
        raise ScenarioError(f"key '{key}': expected a table, got {v!r}")
    bad = set(v) - allowed
    if bad:
        raise ScenarioError(
            f"unknown key '{key}.{sorted(bad)[0]}': expected one of {', '.join(sorted(allowed))}"
        )
    return v


def _wave(v: Any, key: str):
    if not isinstance(v, dict):
        raise ScenarioError(f"key '{key}': expected a waveform table {{ type = ... }}, got {v!r}")
    kind = v.get("type")
    if kind not in KINDS:
        raise ScenarioError(
            f"key '{key}.type': expected one of {', '.join(KINDS)}, got {kind!r}"
        )
    args = {k: val for k, val in v.items() if k != "type"}
    _table(args, key, _WAVE_KEYS[kind])
    missing = _WAVE_REQUIRED[kind] - set(args)
    if missing:
        raise ScenarioError(f"key '{key}': {kind} needs '{sorted(missing)[0]}'")
    out = {}
    for k, val in args.items():
        if k in ("amplitudes", "frequencies", "phases"):
            if not isinstance(val, list):
                raise ScenarioError(f"key '{key}.{k}': expected a list of numbers, got {val!r}")
            out[k] = tuple(
                _num(e, f"{key}.{k}[{i}]", positive=(k == "frequencies"))
                for i, e in enumerate(val)
            )
        else:
            out[k] = _num(val, f"{key}.{k}", positive=k in ("frequency", "duration"))
    try:
        return KINDS[kind](**out)
    except ValueError as err:
        raise ScenarioError(f"key '{key}': {err}") from err


def _profile(v: Any, key: str) -> Profile3:
    _table(v, key, {"x", "y", "z"})
    axes = {}
    for ax in "xyz":
        terms = v.get(ax, [])
        if isinstance(terms, dict):
            terms = [terms]
        if not isinstance(terms, list):
            raise ScenarioError(f"key '{key}.{ax}': expected a list of waveforms, got {terms!r}")
        axes[ax] = Axis(tuple(_wave(t, f"{key}.{ax}[{i}]") for i, t in enumerate(terms)))
    return Profile3(**axes)


def scenario_from_dict(d: dict, where: str = "scenario", base_dir: Path | None = None) -> Scenario:
    """Build a Scenario from a parsed TOML table; raises ScenarioError naming the bad key.
    ``base_dir``: where a ``plant.base`` device file's relative path starts (the file's folder)."""
    _table(d, where, _TOP)
    for req in ("id", "duration", "force"):
        if req not in d:
            raise ScenarioError(f"{where}: missing key '{req}'")
    sid = d["id"]
    if isinstance(sid, bool) or not isinstance(sid, int | str):
        raise ScenarioError(f"key 'id': expected an integer or string, got {sid!r}")
    w = f"scenario {sid!r}"
    kw: dict[str, Any] = {
        "id": sid,
        "name": str(d.get("name", sid)),
        "duration": _num(d["duration"], f"{w}: duration", positive=True),
        "force": _profile(d["force"], f"{w}: force"),
    }
    if "start" in d:
        kw["start"] = _vec3(d["start"], f"{w}: start")
    if "desired" in d:
        kw["desired"] = _profile(d["desired"], f"{w}: desired")
    if "hand" in d:
        h = _table(d["hand"], f"{w}: hand", {"stiffness", "damping", "rest"})
        kw["hand"] = Hand(
            _num(h.get("stiffness", 0.0), f"{w}: hand.stiffness", nonneg=True),
            _num(h.get("damping", 0.0), f"{w}: hand.damping", nonneg=True),
            _vec3(h["rest"], f"{w}: hand.rest") if "rest" in h else None,
        )
    if "observer" in d:
        o = _table(d["observer"], f"{w}: observer", {f.name for f in dataclasses.fields(ObserverGains)})
        kw["observer"] = ObserverGains(
            **{k: _num(v, f"{w}: observer.{k}", positive=True) for k, v in o.items()}
        )
    for b in ("hysteresis", "gravity"):
        if b in d:
            if not isinstance(d[b], bool):
                raise ScenarioError(f"key '{w}: {b}': expected true or false, got {d[b]!r}")
            kw[b] = d[b]
    if "dt" in d:
        kw["dt"] = _num(d["dt"], f"{w}: dt", positive=True)
    if "edge_window" in d:
        kw["edge_window"] = _num(d["edge_window"], f"{w}: edge_window", nonneg=True)
    if "plant_substeps" in d:
        n = d["plant_substeps"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ScenarioError(f"key '{w}: plant_substeps': expected an integer ≥ 1, got {n!r}")
        kw["plant_substeps"] = n
    if "paper" in d:
        keys = {f.name for f in dataclasses.fields(PaperRow)}
        pr = _table(d["paper"], f"{w}: paper", keys)
        kw["paper"] = PaperRow(**{k: _num(pr.get(k), f"{w}: paper.{k}") for k in sorted(keys)})
    if "notes" in d:
        kw["notes"] = str(d["notes"])
    if "scene" in d:
        kw["scene"] = _scene(d["scene"], w)
        if "desired" in d and kw["scene"] is not None:
            raise ScenarioError(f"key '{w}: scene': a scenario has a desired force or a scene, not both")
    if "plant" in d:
        try:
            kw["plant"] = plant_spec(d["plant"], w, base_dir)
        except DeviceFileError as err:
            raise ScenarioError(str(err)) from None
    return Scenario(**kw)


def _scene(v: Any, w: str) -> dict | None:
    if not isinstance(v, dict):
        raise ScenarioError(f"key '{w}: scene': expected a table, e.g. {{ type = \"wall\", ... }}, got {v!r}")
    kind = v.get("type", "none")
    if kind not in SURFACE_KEYS:
        raise ScenarioError(f"key '{w}: scene.type': expected one of "
                            + ", ".join(repr(k) for k in SURFACE_KEYS) + f" (a desired force of time is "
                            f"the 'desired' table), got {kind!r}")
    try:
        spec = parse_surface(v, kind)
    except SceneError as err:
        raise ScenarioError(f"key '{w}: scene.{err.key}'{err.text}") from None
    return None if kind == "none" else spec


def parse_scenarios(text: str, source: str = "<string>", base_dir: Path | None = None) -> list[Scenario]:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{source}: not valid TOML: {err}") from err
    bad = set(doc) - {"scenario"}
    if bad:
        raise ScenarioError(f"{source}: unknown top-level key '{sorted(bad)[0]}': expected [[scenario]]")
    entries = doc.get("scenario")
    if not isinstance(entries, list) or not entries:
        raise ScenarioError(f"{source}: no [[scenario]] tables found")
    out = [scenario_from_dict(e, f"{source}: scenario[{i}]", base_dir) for i, e in enumerate(entries)]
    ids = [s.id for s in out]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise ScenarioError(f"{source}: duplicate scenario id {sorted(map(str, dup))[0]!r}")
    return out


def load_scenario_file(path: str | Path) -> list[Scenario]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError(f"cannot read scenario file {p}: {err.strerror}") from err
    return parse_scenarios(text, str(p), p.parent)


def paper_scenarios() -> dict[int, Scenario]:
    """The built-in scenarios by id: the paper's S1–S6 and S7 (free motion, a wall, release)."""
    text = resources.files(__package__).joinpath("paper_scenarios.toml").read_text("utf-8")
    return {s.id: s for s in parse_scenarios(text, "paper_scenarios.toml")}
