"""``haptics known-edges``: how well jkf would follow force edges if it were TOLD when they happen.

jkf (estimator/jump_kf.py) finds a square-wave edge with its GLR test about 3 samples after it, and
for those samples it reports the old force, at 180° from the new one on a reversal. This tool
measures what is left without that detection cost. :class:`KnownEdgeJKF` is jkf given the sample
of every edge of the scenario's force profile. From the first sample that carries information
about the change (the one after the edge: the new force acts over the interval that ends there)
it reports its own GLR candidate for exactly that change time — the maximum-likelihood correction
ν̂ = C⁻¹b on all samples since — and commits it ``window`` samples after the edge; its own
detector is off during those samples and on everywhere else. It knows when, not how much.

It is not causal (it is given the schedule of the user's input), but it is not a bound either: a
filter with a better model of the quantised counts could extract more from the same samples
(tools/report/edge_bound.py gives the bound: the samples whose counts are those of the world without the
edge). What it shows is what detection costs this filter, and what is left when detection is
free. Its first corrections come from one or two samples, so they are large and noisy: a
direction nearer random than the old force's (which flatters the mean direction error) and a
worse magnitude error than jkf's. The result depends on ``window`` a little; compare several.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence

import numpy as np

from estimator import mat3
from estimator.jump_kf import STEADY_SCALE, JumpKF, JumpKFState, _correct
from estimator.metrics import direction_error_deg, table3
from estimator.scenario import Scenario, paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.offline import RunResult, run_scenario, scenario_params

WINDOW = 6  # samples after an edge at which the known-time correction is committed


class KnownEdgeJKF(JumpKF):
    """jkf told the sample index of each force edge (module docstring). It counts its own steps
    from ``init`` (sample 0), so one instance serves one run."""

    def __init__(self, c_d: float, bits: int, dt: float, edge_samples: Sequence[int],
                 window: int = WINDOW) -> None:
        super().__init__(c_d, dt, bits, tau_u=STEADY_SCALE, order=1, space="task")  # jkf's rule
        self._detect = self.threshold  # jkf's own detector, off while an edge is being told
        self.edges = sorted(int(k) for k in edge_samples)
        if window < 1 or window >= self.window:
            raise ValueError(f"window must be in 1..{self.window - 1} (the GLR bank's length), got {window}")
        self.commit = int(window)
        self.name = "jkf_known_edges"
        self._k = -1

    def init(self, terms) -> JumpKFState:
        self._k = -1
        return super().init(terms)

    def step(self, state: JumpKFState, terms, tau_a, dt: float) -> tuple[JumpKFState, tuple]:
        self._k += 1
        k = self._k
        told = any(e + 1 <= k <= e + self.commit for e in self.edges)
        self.threshold = float("inf") if told else self._detect
        new, tau = super().step(state, terms, tau_a, dt)
        for e in self.edges:
            age = self._k - (e + 1)  # the candidate started at the first informative sample
            if not 0 <= age < self.commit:
                continue
            hit = np.flatnonzero(new.age == age)
            if hit.size == 0:
                continue
            z, P = _correct(new.z, new.P, new.D, new.b, new.C, int(hit[0]))
            tau = mat3.matTvec(terms.Jinv, (float(z[6]), float(z[7]), float(z[8])))  # J⁻ᵀ F
            if age == self.commit - 1:
                new = JumpKFState(z, P, new.D, new.b, new.C, -np.ones_like(new.age), new.jumps + 1)
        return new, tau


def edge_samples(scn: Scenario) -> list[int]:
    return [int(round(e / scn.dt)) for e in scn.force.edges(scn.duration) if 0.0 < e < scn.duration]


def known_edge_run(scn: Scenario, sensing: Sensing, compensated: bool = False,
                   window: int = WINDOW) -> RunResult:
    params = scenario_params(scn)
    obs = KnownEdgeJKF(params.c_d, sensing.encoder_bits, scn.dt, edge_samples(scn), window)
    return run_scenario(scn, "jkf", params=params, observer=obs, sensing=sensing, compensated=compensated)


def means(res: RunResult) -> tuple[float, float]:
    """The report's mean direction error [deg] and mean magnitude error [%] (every valid sample)."""
    t = table3(res.t, res.F_true, res.F_hat)
    return t["mean_direction_error_deg"], t["mean_magnitude_error_pct"]


def after_edge_profile(res: RunResult, n: int = 8) -> list[float]:
    """Mean direction error [deg] over the edges at 0, 1, … n−1 samples after each edge."""
    de = direction_error_deg(res.F_true, res.F_hat)
    rows = [de[k:k + n] for k in edge_samples(res.scenario) if k + n <= len(de)]
    return [round(float(v), 2) for v in np.mean(rows, axis=0)] if rows else []


def compare(scn: Scenario, bits: int, compensated: bool, window: int = WINDOW) -> dict:
    sensing = Sensing("encoder_kalman", bits)
    base = run_scenario(scn, "jkf", sensing=sensing, compensated=compensated)
    told = known_edge_run(scn, sensing, compensated, window)
    p = scn.paper
    (jd, jm), (kd, km) = means(base), means(told)
    return {"scenario": scn.id, "encoder_bits": bits, "compensated": compensated, "window": window,
            "jkf_deg": jd, "jkf_pct": jm, "known_edges_deg": kd, "known_edges_pct": km,
            "paper_deg": None if p is None else p.mean_direction_error_deg,
            "paper_pct": None if p is None else p.mean_magnitude_error_pct,
            "jkf_after_edge_deg": after_edge_profile(base),
            "known_edges_after_edge_deg": after_edge_profile(told)}


def add_parser(sub) -> None:
    p = sub.add_parser("known-edges", help="jkf told when the force edges happen (what detection costs)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", default="1,3,5",
                   help="scenario ids with square-wave forces (default 1,3,5)")
    p.add_argument("--encoder-bits", type=int, default=14, help="encoder resolution (default 14)")
    p.add_argument("--window", type=int, default=WINDOW, help=f"commit the correction this many samples "
                   f"after the edge (default {WINDOW})")
    p.add_argument("--json", metavar="PATH", help="also write the rows here")
    p.set_defaults(func=run)


def run(args) -> int:
    scns = paper_scenarios()
    try:
        ids = [int(s) for s in str(args.scenarios).split(",") if s.strip()]
    except ValueError:
        raise SystemExit("haptics known-edges: --scenarios must be comma-separated ids, "
                         f"got {args.scenarios!r}") from None
    rows = []
    for i in ids:
        if i not in scns:
            raise SystemExit(f"haptics known-edges: no built-in scenario {i} (have {sorted(scns)})")
        scn = scns[i]
        if not edge_samples(scn):
            print(f"S{i}: no force edges, skipped")
            continue
        for comp in ((False, True) if scn.hysteresis else (False,)):
            r = compare(scn, args.encoder_bits, comp, args.window)
            rows.append(r)
            tag = " compensated" if comp else ""
            print(f"S{i}{tag} {args.encoder_bits} bit (dir ° / mag %): jkf {r['jkf_deg']:.2f} / "
                  f"{r['jkf_pct']:.2f}, told the edges {r['known_edges_deg']:.2f} / "
                  f"{r['known_edges_pct']:.2f}, "
                  f"paper {r['paper_deg']} / {r['paper_pct']}; direction after each edge "
                  f"{r['known_edges_after_edge_deg']} (jkf {r['jkf_after_edge_deg']})", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
        print(f"wrote {args.json}")
    return 0
