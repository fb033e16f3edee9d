"""``haptics bench offline``: real-time factor of the offline pipeline (S2 by default).

Runs the same code as ``haptics report`` (plant + ControlStep per sample) after one short warm-up
run (numba compilation is excluded). Real-time factor = simulated time / wall time.
"""

from __future__ import annotations

import statistics

from estimator.scenario import paper_scenarios
from tools.runner import ESTIMATORS, run_scenario


def add_run_args(p) -> None:
    p.add_argument("--scenario", type=int, default=2, help="built-in scenario id (default 2)")
    p.add_argument("--repeats", type=int, default=3, help="runs per estimator (median is reported)")


def run(args) -> dict:
    scn = paper_scenarios()[args.scenario]
    run_scenario(scn.with_(duration=0.05), "momentum")  # warm-up: compile the kernels
    run_scenario(scn.with_(duration=0.05), "ndo")
    per = {}
    for est in ESTIMATORS:
        per[est] = statistics.median(run_scenario(scn, est).realtime_factor
                                     for _ in range(max(1, args.repeats)))
    return {
        "scenario": scn.id,
        "pipeline": "plant (RK4, 1 kHz) + ControlStep (FK, model terms, observer)",
        "realtime_factor": min(per.values()),
        "realtime_factor_by_estimator": per,
        "sample_period_s": scn.dt,
    }
