"""``haptics bench estimator``: cost per 1 kHz cycle of the model-based estimators (estimator/jump_kf.py).

On quantised S1 angles (``--bits``, default 14): the estimator's own step (``jkf``, ``jkf_rate``,
``jkf_brake``: predict, update and the GLR bank) and a whole ControlStep cycle with it — kinematics,
model terms, estimator — beside the same cycle with the Kalman velocity filter and the momentum
observer. ``jkf_brake`` runs as the daemon runs it, behind the still-joint guard with the
force-approximation controller and the linear brake map (its held-joint test is part of its step;
the whole cycle then includes the controller), and so does ``auto`` (estimator/imm.py: the three
rules as the modes of one IMM filter, in one compiled call). The whole cycle of the joint-state
estimators is the compiled cycle (estimator/compiled_cycle.py); the estimator-only column is the
estimator's own Python call, which returns its state as arrays (a cost the compiled cycle does not
pay). The estimator's budget is p99 ≤ 100 µs per cycle (it runs inside the daemon's 1 kHz loop).
The whole cycles are timed as the daemon's loop runs them: under its real-time set-up
(``driver.bus.rt.apply``: heap frozen, collector off), a gen-0 collection between cycles.
"""

from __future__ import annotations

import argparse
import time

from driver.bus import rt
from estimator.assembly import build_step
from estimator.control_step import ControlStep, Measurement
from estimator.params import PAPER
from estimator.registry import JOINT_STATE
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from tools.bench.kalman import _percentiles

BUDGET_P99_US = 100.0
#: run as the daemon runs them with brakes: behind the still-joint guard, with the controller
BRAKED = ("jkf_brake", "auto")


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=5000, help="cycles per timing run (default 5000)")
    p.add_argument("--bits", type=int, default=14, help="encoder resolution [bits] (default 14)")


def _cycle(step: ControlStep, thetas: list, dt: float) -> tuple[list[int], list[int]]:
    """(whole-cycle ns, estimator-only ns) per sample, in two passes over the same samples: the
    whole cycles alone, as the daemon runs them, then the estimator's own step on each cycle's
    state (the Python call of the estimator, on the model terms of that cycle)."""
    clock = time.perf_counter_ns
    st = step.initial_state(Measurement(0.0, thetas[0]))
    whole = []
    # as the daemon's loop runs it: its real-time set-up (heap frozen, collector off), a gen-0
    # collection in the slack between cycles — not one landing inside a timed step
    hygiene = rt.apply()
    try:
        for k in range(1, len(thetas)):
            t0 = clock()
            st, _, _ = step.step(st, Measurement(k * dt, thetas[k]))
            whole.append(clock() - t0)
            rt.idle_collect()
    finally:
        rt.restore(hygiene)
    st = step.initial_state(Measurement(0.0, thetas[0]))
    obs = step.observer
    own = []
    for k in range(1, len(thetas)):
        st, _, _ = step.step(st, Measurement(k * dt, thetas[k]))
        ob, ta = st.obs, st.tau_applied  # (decoded from the compiled cycle's array: not timed)
        terms = step.dyn.terms(thetas[k], obs.rate(ob) if step.joint_state else (0.0,) * 3,
                               st.x, step.kin.jacobian_flat(st.x))
        t0 = clock()
        obs.step(ob, terms, ta, dt)  # a pure function: the same state again
        own.append(clock() - t0)
    return whole, own


def run(args) -> dict:
    from firmware_sim.offline import encoder_reading, run_scenario

    steps = max(100, int(args.steps))
    scn = paper_scenarios()[1]
    res = run_scenario(scn, "momentum")
    dt = scn.dt
    params = PAPER.without_gravity()
    sensing = Sensing("encoder_kalman", int(args.bits))
    read = encoder_reading(sensing)
    th = [read(tuple(res.theta[k % len(res.theta)])) for k in range(steps + 1)]
    out: dict = {"steps": steps, "encoder_bits": sensing.encoder_bits, "budget_p99_us": BUDGET_P99_US,
                 "cost_us": {}}
    cases = {name: build_step(params, name, dt=dt, bits=sensing.encoder_bits, controlled=name in BRAKED)
             for name in JOINT_STATE}
    cases["kalman_velocity+momentum"] = build_step(params, "momentum", dt=dt, gain=5000.0,
                                                   velocity=sensing.velocity_filter(dt))
    for name, step in cases.items():
        whole, own = _cycle(step, th, dt)
        out["cost_us"][name] = {"estimator": _percentiles(own), "control_step": _percentiles(whole)}
    # the budget is the whole cycle's (what the daemon's loop pays)
    out["within_budget"] = all(c["control_step"]["p99"] <= BUDGET_P99_US
                               for n, c in out["cost_us"].items() if n in JOINT_STATE)
    return out
