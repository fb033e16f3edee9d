"""``haptics bench offline``: real-time factor of the offline pipeline.

Runs the same code as ``haptics report`` (plant + ControlStep per sample) after a short warm-up
run (numba compilation excluded). Real-time factor = simulated time / wall time, median of
``--repeats`` runs.

* ``realtime_factor`` — S2 (free motion): plant + observers, the slowest of the three estimators.
* ``full_pipeline`` — S6 (hysteresis on): plant with stick–slip + particle brakes + observer +
  force-approximation controller (+ the shadow controller call for the output-error metric),
  uncompensated and with the host's Preisach inverse.
"""

from __future__ import annotations

import statistics

from estimator.scenario import paper_scenarios
from firmware_sim.offline import ESTIMATORS, identified_host_model, run_scenario, scenario_params


def add_run_args(p) -> None:
    p.add_argument("--scenario", type=int, default=2, help="free-motion scenario id (default 2)")
    p.add_argument("--full-scenario", type=int, default=6,
                   help="scenario for the full pipeline with brakes and controller (default 6)")
    p.add_argument("--repeats", type=int, default=3, help="runs per case (the median is reported)")


def _rtf(scn, est: str, repeats: int, **kw) -> float:
    return statistics.median(run_scenario(scn, est, **kw).realtime_factor for _ in range(max(1, repeats)))


def run(args) -> dict:
    S = paper_scenarios()
    scn, full = S[args.scenario], S[args.full_scenario]
    for warm in (scn, full):  # compile the kernels
        for est in ("momentum", "ndo"):
            run_scenario(warm.with_(duration=0.05), est)
    identified_host_model(scenario_params(full))
    run_scenario(full.with_(duration=0.05), "momentum", compensated=True)
    per = {est: _rtf(scn, est, args.repeats) for est in ESTIMATORS}
    fp = {est: _rtf(full, est, args.repeats) for est in ESTIMATORS}
    fp_comp = _rtf(full, "momentum", args.repeats, compensated=True)
    return {
        "scenario": scn.id,
        "pipeline": "plant (RK4, 1 kHz) + ControlStep (FK, model terms, observer)",
        "realtime_factor": min(per.values()),
        "realtime_factor_by_estimator": per,
        "full_pipeline": {
            "scenario": full.id,
            "pipeline": "plant with stick-slip + particle brakes + ControlStep with observer and "
                        "force-approximation controller",
            "realtime_factor": min(min(fp.values()), fp_comp),
            "realtime_factor_by_estimator": fp,
            "realtime_factor_compensated_momentum": fp_comp,
        },
        "sample_period_s": scn.dt,
    }
