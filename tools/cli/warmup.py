"""Compile every numba kernel once, in one process: ``python -m tools.cli.warmup``.

numba writes its on-disk cache next to the sources the first time a kernel runs. Doing that once,
before tests or tools start several processes at the same time, avoids the cost in every process
and any race between processes writing the same cache file.
"""

from __future__ import annotations

import sys
import time


def main() -> int:
    t0 = time.perf_counter()
    from estimator.augmented_kf import AugmentedKF
    from estimator.registry import JOINT_STATE
    from estimator.scenario import paper_scenarios
    from estimator.sensing import Sensing
    from firmware_sim.offline import run_scenario, scenario_params

    S = paper_scenarios()
    short = {k: s.with_(duration=0.03) for k, s in S.items()}
    for est in ("ndo", "momentum"):
        run_scenario(short[1], est)  # free motion
        run_scenario(short[4], est)  # controller + brakes + stick–slip
    run_scenario(short[6], "momentum", compensated=True)  # hysteresis + identified inverse
    run_scenario(short[2], "momentum", sensing=Sensing("encoder_kalman", 14))
    params = scenario_params(S[2])
    run_scenario(short[2], "akf", observer=AugmentedKF(params.c_d, bits=14),
                 sensing=Sensing("encoder_kalman", 14))
    for est in JOINT_STATE:
        run_scenario(short[4], est, sensing=Sensing("encoder_kalman", 14))
    from tools.bench.reference import stages_us

    stages_us(samples=20)  # the benches' per-stage loops (tools/bench/stage_loops.py)
    print(f"numba kernels compiled and cached in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
