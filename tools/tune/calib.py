"""Calibration of ``auto``'s F_hat_std on a case set: ``python -m tools.tune.calib --set val``.

F_hat_std² = s²·a + κ²·b + c per component, with a = diag(Jᵀ Cov τ̂ J), b = diag(Jᵀ diag(u²) J)
(u the brake magnitudes of the cycle) and c = diag(Jᵀ diag(u²·held/3) J) (estimator/imm.py
``force_std``). One run per case records a, b, c and the error; the grid of (s = ``std_scale``,
κ = ``brake_sigma``) is then scored without rerunning: the number of cases whose 2σ coverage lies
in 90–98 %, ties broken by the mean distance of the coverage from 95 %.

``--per-mode`` scores a richer rule instead, to see whether one helps: a = Σ_j μ_j (s_j² A_j +
s_sp² S_j), A_j = diag(Jᵀ P_τ,j J) mode j's own covariance and S_j = (Jᵀ(τ_j − τ̂))² its spread
from the mixture (with every s_j = s_sp = s it is the rule above: the mixture's covariance is
Σ μ_j (P_τ,j + (τ_j − τ̂)(τ_j − τ̂)ᵀ)), and κ apart for hosts with and without hysteresis
compensation: 6 parameters on a coarser grid (2026-12-22 on ``val``: 37 of 69 cases in range at
best, against 34 for the two-parameter rule; not taken, docs/auto-estimator-study.md says why).
"""

from __future__ import annotations

import argparse
import itertools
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
#: --per-mode: s_jkf, s_jkf_rate, s_jkf_brake, s_spread, κ with compensation, κ without
MODE_GRID = ((0.3, 0.5, 0.7, 0.9), (0.6, 0.8, 1.0, 1.2), (0.6, 0.8, 1.0, 1.2), (0.5, 0.9, 1.2),
             (0.1, 0.15, 0.2), (0.15, 0.3, 0.6))


def record(case: Case, per_mode: bool = False) -> dict:
    """Per valid sample: the error F_in − F̂ and the three variance parts a, b, c (module docstring);
    with ``per_mode`` also μ and each mode's parts A_j, S_j (``--per-mode``)."""
    kin = Kinematics(scenario_params(case.scenario))
    a, b, c, mu, aj, sj = [], [], [], [], [], []
    prev = [(0.0, 0.0, 0.0)]
    obs = make_observer(case, AUTO_CONFIG)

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
        if not per_mode:
            return
        B = np.linalg.inv(J).T  # J⁻ᵀ: a task-space mode's force state -> joint torque
        tau = np.array(inner.tau)
        A_j, S_j = [], []
        for j, m in enumerate(obs.modes):
            z, P = obs.mode_state(inner, j)
            G = B if m.space == "task" else np.eye(3)
            A_j.append(np.einsum("ij,ik,kj->j", J, G @ P[6:9, 6:9] @ G.T, J))
            S_j.append((J.T @ (G @ z[6:9] - tau)) ** 2)
        mu.append(obs.probabilities(inner))
        aj.append(A_j)
        sj.append(S_j)

    res = run_scenario(case.scenario, "auto", observer=obs, compensated=case.compensated,
                       sensing=case.sensing, record=hook)
    m = valid_mask(res.t, res.F_true)
    out = {"err": np.abs(res.F_true - res.F_hat)[m], "a": np.array(a)[m], "b": np.array(b)[m],
           "c": np.array(c)[m], "compensated": case.compensated}
    if per_mode:
        out.update(mu=np.array(mu)[m], aj=np.array(aj)[m], sj=np.array(sj)[m])
    return out


def coverage(r: dict, s: float, k: float) -> float:
    std = np.sqrt(s * s * r["a"] + k * k * r["b"] + r["c"])
    return float((r["err"] <= 2.0 * std).mean())


def coverage_per_mode(r: dict, s_modes: tuple, s_spread: float, k_comp: float, k_lin: float) -> float:
    """The 2σ coverage of the ``--per-mode`` rule (module docstring)."""
    w = r["mu"][:, :, None]
    s2 = np.asarray(s_modes, float)[None, :, None] ** 2
    k = k_comp if r["compensated"] else k_lin
    var = (w * (s2 * r["aj"] + s_spread * s_spread * r["sj"])).sum(1) + k * k * r["b"] + r["c"]
    return float((r["err"] <= 2.0 * np.sqrt(var)).mean())


def _score(cov: np.ndarray) -> tuple[int, float]:
    return int(((cov >= 0.90) & (cov <= 0.98)).sum()), -float(np.abs(cov - 0.95).mean())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.tune.calib", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--set", default="val", help="the case set (tools/tune/cases.py; default val)")
    p.add_argument("--per-mode", action="store_true",
                   help="score the per-mode rule of the module docstring instead of (s, κ)")
    a = p.parse_args(argv)
    recs = []
    for case in case_set(a.set):
        try:
            recs.append((case.name, record(case, a.per_mode)))
        except WorkspaceError:
            continue
    cfg = AUTO_CONFIG
    if a.per_mode:
        now = _score(np.array([coverage(r, cfg.std_scale, cfg.brake_sigma) for _, r in recs]))
        best = []
        for p6 in itertools.product(*MODE_GRID):
            cov = np.array([coverage_per_mode(r, p6[:3], *p6[3:]) for _, r in recs])
            best.append((*_score(cov), p6))
        best.sort(key=lambda g: (g[0], g[1]), reverse=True)
        print(f"{len(recs)} cases; AUTO_CONFIG's rule: {now[0]} in 90–98 %, mean |coverage − 95 %| "
              f"{-100 * now[1]:.1f} pp")
        for n_in, dist, p6 in best[:8]:
            print(f"s_modes {p6[:3]} s_spread {p6[3]} κ compensated {p6[4]} uncompensated {p6[5]}: "
                  f"{n_in} of {len(recs)} in 90–98 %, mean |coverage − 95 %| {-100 * dist:.1f} pp")
        return 0
    grid = []
    for s in SCALES:
        for k in KAPPAS:
            cov = np.array([coverage(r, s, k) for _, r in recs])
            grid.append((*_score(cov), s, k, cov))
    grid.sort(key=lambda g: (g[0], g[1]), reverse=True)
    print(f"{len(recs)} cases; AUTO_CONFIG has std_scale {cfg.std_scale}, brake_sigma {cfg.brake_sigma}")
    for n_in, dist, s, k, cov in grid[:8]:
        print(f"std_scale {s:4.2f} brake_sigma {k:4.2f}: {n_in} of {len(recs)} cases in 90–98 %, mean "
              f"|coverage − 95 %| {-100 * dist:.1f} pp, median {100 * np.median(cov):.1f} %, "
              f"min {100 * cov.min():.1f} %, max {100 * cov.max():.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
