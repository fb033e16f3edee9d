"""The host's step is a pure function of (state, measurement): a throwaway call changes nothing.

The daemon, the offline runner and the HIL tests share one ControlStep; replaying, comparing
inputs (``compare_inputs``) or re-running a cycle is safe only if no call mutates shared state
(preallocated buffers, caches, observer or brake-map state)."""

from __future__ import annotations

import math

import pytest

from driver.config import parse_config
from driver.daemon import build_step
from driver.protocol import decode_wire
from estimator.control_step import ControlStep, Measurement
from estimator.force_approx import ForceApproximation
from estimator.scenario import paper_scenarios
from firmware_sim.encoder_node import quantise, to_wire
from firmware_sim.offline import host_brake_map, observer_for, scenario_params

CONFIGS = {
    "momentum, S3 profile": {"scene": {"type": "profile", "scenario": 3}},
    "ndo, S5 profile": {"observer": {"kind": "ndo"}, "scene": {"type": "profile", "scenario": 5}},
    "jkf, wall": {"observer": {"kind": "jkf"},
                  "scene": {"type": "wall", "point": [0.0, 0.0, 0.112], "normal": [0.0, 0.0, 1.0]}},
    "jkf_rate, sphere": {"observer": {"kind": "jkf_rate"},
                         "scene": {"type": "sphere", "center": [0.0, 0.0, 0.110], "radius": 0.004}},
    "jkf_brake, S4 profile": {"observer": {"kind": "jkf_brake"}, "scene": {"type": "profile", "scenario": 4}},
    "difference, viscous": {"velocity": {"filter": "difference"}, "scene": {"type": "viscous", "b": 2.0}},
}


def _measurements(step, x0, n: int = 300) -> list[Measurement]:
    """Encoder-quantised joint angles along a wobble through the start pose."""
    th0 = step.kin.theta(*x0)
    out = []
    for k in range(n):
        a = 0.02 * math.sin(2 * math.pi * 3.0 * k * 1e-3)
        th = (th0[0] + a, th0[1] - 0.7 * a, th0[2] + 0.4 * a)
        out.append(Measurement(k * 1e-3, tuple(decode_wire(to_wire(quantise(t, 14), 14), 14) for t in th)))
    return out


def _run(step, meas, x0, throwaway: bool, desired=None) -> list:
    state = step.initial_state(meas[0], x0)
    out = []
    for m in meas[1:]:
        F_d = None if desired is None else desired(m.t)
        if throwaway:  # an extra call on the last state with the last measurement
            step.step(state, out[-1][2] if out else meas[0], F_d)
        state, cmd, tel = step.step(state, m, F_d)
        out.append((cmd, tel, m))
    return [(cmd, tel) for cmd, tel, _ in out]


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_a_throwaway_step_changes_no_later_output(name: str) -> None:
    cfg = parse_config(CONFIGS[name])
    x0 = cfg.scenario.start if cfg.scenario is not None else (0.0, 0.0, 0.110)
    plain, extra = build_step(cfg), build_step(cfg)
    meas = _measurements(plain, x0)
    _same(_run(plain, meas, x0, throwaway=False), _run(extra, meas, x0, throwaway=True))


def _same(a: list, b: list) -> None:
    braked = sum(any(c != 0.0 for c in cmd.current) for cmd, _ in a)
    assert braked > 0, "the run must exercise the brakes (controller, brake map)"
    for k, ((ca, ta), (cb, tb)) in enumerate(zip(a, b, strict=True)):
        assert ca == cb and ta == tb, f"sample {k + 1}: a throwaway step changed the output"


def test_a_throwaway_step_leaves_a_stateful_brake_map_alone() -> None:
    # S6's host: jump-detecting Kalman filter, hysteresis-compensating (stateful) brake map
    scn = paper_scenarios()[6]
    params = scenario_params(scn)

    def make() -> ControlStep:
        return ControlStep(params, observer_for(scn, "jkf_rate", params, 14), dt=scn.dt,
                           controller=ForceApproximation(params, dt=scn.dt),
                           brake_map=host_brake_map(scn, params, True, scn.dt))

    plain, extra = make(), make()
    meas = _measurements(plain, scn.start)
    F_d = scn.desired
    _same(_run(plain, meas, scn.start, False, F_d), _run(extra, meas, scn.start, True, F_d))
