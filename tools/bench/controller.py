"""``haptics bench controller``: per-call cost of the force-approximation controller.

Each call is timed on its own (perf_counter_ns) over a pool of random reachable states: random
pose, joint rates with exact zeros and still-band values, random desired and user forces; half
of the calls use a surface weight. Budget: ≤ 50 µs per call at 1 kHz. scipy's ``lsq_linear`` on
the same problems is timed on a few calls for scale.
"""

from __future__ import annotations

import time

import numpy as np

from estimator.dynamics import Dynamics
from estimator.force_approx import STILL_EPS, ForceApproximation, surface_weight, user_torque
from estimator.kinematics import Kinematics, WorkspaceError
from estimator.params import PAPER

BUDGET_US = 50.0


def add_run_args(parser) -> None:
    parser.add_argument("--calls", type=int, default=20000, help="timed controller calls (default 20000)")
    parser.add_argument("--states", type=int, default=500, help="random states in the pool (default 500)")
    parser.add_argument("--seed", type=int, default=0)


def random_problems(n: int, seed: int = 0) -> list[tuple]:
    """n controller argument tuples (terms, F_user, F_d, tau_user, S) at random states."""
    kin = Kinematics(PAPER)
    dyn = Dynamics(PAPER, kin)
    rng = np.random.default_rng(seed)
    out: list[tuple] = []
    while len(out) < n:
        x = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.07, 0.16))
        try:
            kin.check_pose(x)
            theta, J, _ = kin.evaluate(x)
            kind = rng.integers(0, 3, 3)
            qd = tuple(float(v) for v in np.where(
                kind == 0, 0.0, np.where(kind == 1, rng.uniform(-STILL_EPS, STILL_EPS, 3),
                                         rng.uniform(-5.0, 5.0, 3))))
            terms = dyn.terms(theta, qd, x, J)
        except WorkspaceError:
            continue
        F_user = tuple(float(v) for v in rng.normal(0.0, 3.0, 3))
        F_d = tuple(float(v) for v in rng.normal(0.0, 3.0, 3))
        S = surface_weight(tuple(rng.normal(size=3)), 1e4) if len(out) % 2 else None
        out.append((terms, F_user, F_d, user_torque(terms, F_user), S))
    return out


def _stats(ns: np.ndarray) -> dict:
    us = ns / 1e3
    return {"median_us": round(float(np.median(us)), 3), "p99_us": round(float(np.percentile(us, 99)), 3),
            "max_us": round(float(us.max()), 3), "calls": int(len(us))}


def run(args) -> dict:
    calls, states, seed = int(args.calls), int(args.states), int(args.seed)
    if calls < 1 or states < 1:
        raise SystemExit("--calls and --states must be ≥ 1")
    ctrl = ForceApproximation(PAPER)
    pool = random_problems(states, seed)
    for p in pool:  # compile and warm caches outside the timing
        ctrl(*p)
    ns = np.empty(calls)
    clock = time.perf_counter_ns
    for k in range(calls):
        p = pool[k % states]
        t0 = clock()
        ctrl(p[0], p[1], p[2], p[3], p[4])
        ns[k] = clock() - t0
    res = {"controller": _stats(ns), "budget_us": BUDGET_US, "states": states, "seed": seed}
    res["within_budget"] = bool(res["controller"]["p99_us"] <= BUDGET_US)

    # scipy lsq_linear on the same problems, for scale only
    from scipy.optimize import lsq_linear

    n_ref = min(500, calls)
    ref = np.empty(n_ref)
    for k in range(n_ref):
        terms, _, F_d, tu, S = pool[k % states]
        lo, hi = ctrl.box(terms, tu)
        Sm = np.eye(3) if S is None else np.array(S).reshape(3, 3)
        A = Sm @ np.array(terms.J).reshape(3, 3).T
        b = Sm @ np.array(F_d)
        t0 = clock()
        lsq_linear(A, b, bounds=(lo, hi), method="bvls")
        ref[k] = clock() - t0
    res["scipy_lsq_linear_bvls"] = _stats(ref)
    return res
