"""Calibration of ``auto``'s F_hat_std on a case set: ``python -m tools.tune.calib --set val``.

F_hat_std² = s²·a + κ²·b + c per component, with a = diag(Jᵀ Cov τ̂ J), b = diag(Jᵀ diag(u²) J)
(u the brake magnitudes of the cycle) and c = diag(Jᵀ diag(u²·held/3) J) (estimator/imm.py
``force_std``). One run per case records a, b, c and the error; the grid of (s = ``std_scale``,
κ = ``brake_sigma``) is then scored without rerunning: the number of cases whose 2σ coverage lies
in 90–98 %, ties broken by the mean distance of the coverage from 95 %.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from estimator.imm import AUTO_CONFIG
from estimator.kinematics import Kinematics, WorkspaceError
from estimator.metrics import valid_mask
from firmware_sim.offline import run_scenario, scenario_params
from tools.tune.auto import make_observer
from tools.tune.cases import Case, case_set

SCALES = (0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2)
KAPPAS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.6)


def record(case: Case) -> dict:
    """Per valid sample: the error F_in − F̂ and the three variance parts a, b, c (module docstring)."""
    kin = Kinematics(scenario_params(case.scenario))
    a, b, c = [], [], []
    prev = [(0.0, 0.0, 0.0)]

    def hook(state, tel) -> None:
        inner = state.obs.inner if hasattr(state.obs, "inner") else state.obs
        J = np.array(kin.jacobian_flat(state.x)).reshape(3, 3)
        u2 = np.array([abs(v) for v in prev[0][:3]]) ** 2
        h = np.array(tel.held if tel.held is not None else (False,) * 3, float)
        C = np.array(inner.cov).reshape(3, 3)
        a.append(np.einsum("ij,ik,kj->j", J, C, J))
        b.append(np.einsum("ij,i,ij->j", J, u2, J))
        c.append(np.einsum("ij,i,ij->j", J, u2 * h / 3.0, J))
        prev[0] = state.tau_applied

    res = run_scenario(case.scenario, "auto", observer=make_observer(case, AUTO_CONFIG),
                       compensated=case.compensated, sensing=case.sensing, record=hook)
    m = valid_mask(res.t, res.F_true)
    return {"err": np.abs(res.F_true - res.F_hat)[m], "a": np.array(a)[m], "b": np.array(b)[m],
            "c": np.array(c)[m]}


def coverage(r: dict, s: float, k: float) -> float:
    std = np.sqrt(s * s * r["a"] + k * k * r["b"] + r["c"])
    return float((r["err"] <= 2.0 * std).mean())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.tune.calib", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--set", default="val")
    a = p.parse_args(argv)
    recs = []
    for case in case_set(a.set):
        try:
            recs.append((case.name, record(case)))
        except WorkspaceError:
            continue
    grid = []
    for s in SCALES:
        for k in KAPPAS:
            cov = np.array([coverage(r, s, k) for _, r in recs])
            grid.append((int(((cov >= 0.90) & (cov <= 0.98)).sum()), -float(np.abs(cov - 0.95).mean()), s, k,
                         cov))
    grid.sort(key=lambda g: (g[0], g[1]), reverse=True)
    cfg = AUTO_CONFIG
    print(f"{len(recs)} cases; AUTO_CONFIG has std_scale {cfg.std_scale}, brake_sigma {cfg.brake_sigma}")
    for n_in, dist, s, k, cov in grid[:8]:
        print(f"std_scale {s:4.2f} brake_sigma {k:4.2f}: {n_in} of {len(recs)} cases in 90–98 %, mean "
              f"|coverage − 95 %| {-100 * dist:.1f} pp, median {100 * np.median(cov):.1f} %, "
              f"min {100 * cov.min():.1f} %, max {100 * cov.max():.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
