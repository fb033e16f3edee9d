"""``haptics bench kalman``: the velocity filter's cost per 1 kHz cycle, and the rule that tunes q.

Cost: per-cycle time (three joints) of filterpy's ``KalmanFilter`` (the reference) and of the
hot-path :class:`estimator.kalman.KalmanVelocity`, alone and inside a whole ``ControlStep`` cycle
(the loop budget is compute p99 ≤ 200 µs for the cycle), on quantised S1 angles.

``--tune``: the documented rule for the process-noise density q (``estimator.kalman``): the q
minimising the mean, over the six paper scenarios, of the relative RMS joint-rate error
RMS(θ̂̇ − θ̇) / RMS(θ̇) — every motion counts equally whatever its speed — with the true
trajectories of ideal-sensing runs (momentum observer) sensed through the staggered encoder and the
host decode exactly as the runner does. One q per encoder resolution, for all scenarios.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from estimator.kalman import FilterpyVelocity
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=5000, help="cycles per timing run (default 5000)")
    p.add_argument("--bits", default="14", help="encoder resolution(s), comma-separated (default 14)")
    p.add_argument("--tune", action="store_true", help="also run the q-tuning rule per resolution")


def _percentiles(ns: list[int]) -> dict:
    us = sorted(v / 1e3 for v in ns)
    return {"p50": us[len(us) // 2], "p99": us[int(0.99 * (len(us) - 1))], "mean": statistics.fmean(us)}


def true_trajectories() -> dict:
    """Scenario id → (θ, θ̇) arrays of an ideal-sensing run (momentum observer)."""
    from firmware_sim.offline import run_scenario

    out = {}
    for sid, scn in paper_scenarios().items():
        r = run_scenario(scn, "momentum")
        out[sid] = (r.theta, r.theta_dot, scn.dt)
    return out


def rate_errors(traj: dict, sensing: Sensing) -> dict:
    """Scenario id → RMS(θ̂̇ − θ̇) / RMS(θ̇) with this sensing's encoder and filter."""
    from firmware_sim.offline import encoder_reading

    read = encoder_reading(sensing)
    out = {}
    for sid, (th, qd, dt) in traj.items():
        kf = sensing.velocity_filter(dt)
        st = kf.init(read(tuple(th[0])))
        est = np.zeros_like(qd)
        for k in range(1, len(th)):  # sample 0 initialises (θ̂̇ = 0, the runs start at rest)
            st, est[k] = kf.step(st, read(tuple(th[k])), dt)
        out[sid] = float(np.sqrt(np.mean((est - qd) ** 2)) / np.sqrt(np.mean(qd ** 2)))
    return out


def tune_q(bits: int, traj: dict | None = None, lo: float = 1e-2, hi: float = 1e7) -> dict:
    """The rule: minimise the mean relative rate error over log10 q (bounded golden search)."""
    from scipy.optimize import minimize_scalar

    traj = traj or true_trajectories()

    def cost(lq: float) -> float:
        return statistics.fmean(rate_errors(traj, Sensing("encoder_kalman", bits, 10.0 ** lq)).values())

    res = minimize_scalar(cost, bounds=(math.log10(lo), math.log10(hi)), method="bounded",
                          options={"xatol": 0.02})
    q = 10.0 ** res.x
    per = rate_errors(traj, Sensing("encoder_kalman", bits, q))
    return {"bits": bits, "q": q, "mean_rel_rate_error": statistics.fmean(per.values()),
            "rel_rate_error": {str(k): v for k, v in per.items()}, "evaluations": int(res.nfev)}


def _time_filter(filt, thetas: list[tuple], dt: float) -> list[int]:
    st = filt.init(thetas[0])
    ns = []
    clock = time.perf_counter_ns
    for th in thetas[1:]:
        t0 = clock()
        st, _ = filt.step(st, th, dt)
        ns.append(clock() - t0)
    return ns


def _time_control_step(velocity, thetas: list[tuple], dt: float, rates: list[tuple] | None = None
                       ) -> list[int]:
    """ControlStep cycles (momentum observer, free motion) with this filter, or ideal ``rates``."""
    from estimator.control_step import ControlStep, Measurement
    from estimator.observers import make_observer
    from estimator.params import PAPER

    params = PAPER.without_gravity()
    cs = ControlStep(params, make_observer("momentum", 5000.0, params.c_d), dt=dt, velocity=velocity)
    st = cs.initial_state(Measurement(0.0, thetas[0], rates[0] if rates else None))
    ns = []
    clock = time.perf_counter_ns
    for k in range(1, len(thetas)):
        m = Measurement(k * dt, thetas[k], rates[k] if rates else None)
        t0 = clock()
        st, _, _ = cs.step(st, m)
        ns.append(clock() - t0)
    return ns


def run(args) -> dict:
    from firmware_sim.offline import encoder_reading, run_scenario

    bits_list = [int(b) for b in str(args.bits).split(",")]
    steps = max(100, int(args.steps))
    scn = paper_scenarios()[1]
    res = run_scenario(scn, "momentum")
    dt = scn.dt
    out: dict = {"steps": steps, "joints": 3, "cost_us": {}}
    for bits in bits_list:
        sensing = Sensing("encoder_kalman", bits)
        read = encoder_reading(sensing)
        th = [read(tuple(res.theta[k % len(res.theta)])) for k in range(steps + 1)]
        fast, ref = sensing.velocity_filter(dt), FilterpyVelocity(dt, bits, sensing.q_effective)
        rates = [tuple(res.theta_dot[k % len(res.theta)]) for k in range(steps + 1)]
        cost = {
            "q": sensing.q_effective,
            "kalman_velocity": _percentiles(_time_filter(fast, th, dt)),
            "filterpy": _percentiles(_time_filter(ref, th, dt)),
            "control_step_ideal_sensing": _percentiles(_time_control_step(None, th, dt, rates)),
            "control_step_kalman_velocity": _percentiles(_time_control_step(fast, th, dt)),
            "control_step_filterpy": _percentiles(_time_control_step(ref, th, dt)),
        }
        cost["speedup_p50"] = cost["filterpy"]["p50"] / cost["kalman_velocity"]["p50"]
        out["cost_us"][str(bits)] = cost
    if args.tune:
        traj = true_trajectories()
        out["tune"] = {str(b): tune_q(b, traj) for b in bits_list}
    return out
