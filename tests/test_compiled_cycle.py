"""The compiled cycle (estimator.compiled_cycle) equals the Python stages it replaces, bit for bit.

Both paths of one ControlStep assembly — ``compiled=True`` (the default) and ``compiled=False``
(the readable reference) — step the same encoder-quantised measurements, with the true force
beside them (so the other-input branch runs too), through every scene the compiled path takes;
every telemetry field and command must be identical, and so must the scenario runs' arrays.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from driver.protocol import decode_wire
from estimator.assembly import build_step
from estimator.control_step import Measurement
from estimator.kalman import KalmanVelocity
from estimator.params import PAPER
from estimator.scenario import paper_scenarios
from estimator.scenes import ProfileScene, Sphere, Viscous, Wall
from estimator.sensing import Sensing
from firmware_sim.encoder_node import quantise, to_wire
from firmware_sim.offline import run_scenario

X0 = (0.0, 0.0, 0.110)
SCENES = {
    "none": None,
    "wall": Wall((0.0, 0.0, 0.1102), (0.0, 0.0, 1.0), damping=5.0),
    "sphere": Sphere((0.0, 0.0, 0.1135), 0.004, margin=1e-4),
    "ball inside": Sphere((0.0, 0.001, 0.110), 0.002, inside=True),
    "viscous": Viscous(2.0),
    "profile": ProfileScene(paper_scenarios()[4].desired),
}
ESTIMATORS = ("auto", "jkf", "jkf_rate", "jkf_brake", "ndo", "ndo_best", "momentum", "momentum_lead")
#: the paper's observers run behind the host's Kalman velocity filter (or ideal θ̇, below)
OBSERVERS = ("ndo", "ndo_best", "momentum", "momentum_lead")


def _pair(name: str, **kw):
    """The same assembly twice: the compiled cycle and the Python stages."""
    if name in OBSERVERS and "velocity" not in kw:
        kw["velocity"] = KalmanVelocity(1e-3, 14)
    fast = build_step(PAPER, name, dt=1e-3, bits=14, **kw)
    ref = build_step(PAPER, name, dt=1e-3, bits=14, **kw)
    ref = type(ref)(ref.params, ref.estimator, dt=ref.dt, velocity=ref.velocity, controller=ref.controller,
                    scene=ref.scene, brake_map=ref.brake_map, user_force=ref.user_force, compiled=False)
    assert fast.compiled and not ref.compiled
    return fast, ref


def _measurements(step, n: int = 700, ideal: bool = False) -> list[Measurement]:
    """Quantised angles along a wobble through X0 that crosses the scenes' surfaces, a lost frame
    (a 2-sample interval) and a push that varies, as the true force reading (``ideal``: exact
    angles and their rates)."""
    th0 = step.kin.theta(*X0)
    out, t = [], 0.0
    for k in range(n):
        t += 2e-3 if k == 300 else 1e-3
        a = 0.03 * math.sin(2 * math.pi * 2.0 * t) + (0.004 if (k // 97) % 2 else 0.0)
        th = (th0[0] + a, th0[1] - 0.7 * a, th0[2] + 0.4 * a * math.cos(9 * t))
        F = (0.3 * math.sin(5 * t), -0.2, -1.5 + math.cos(3 * t))
        if ideal:
            ad = (0.06 * math.pi * math.cos(2 * math.pi * 2.0 * t))
            qd = (ad, -0.7 * ad, 0.4 * (ad * math.cos(9 * t) - 9 * a * math.sin(9 * t)))
            out.append(Measurement(t, th, qd, force=F))
            continue
        out.append(Measurement(t, tuple(decode_wire(to_wire(quantise(v, 14), 14), 14) for v in th),
                               force=F))
    return out


def _run(step, meas) -> list:
    st = step.initial_state(Measurement(0.0, meas[0].theta, meas[0].theta_dot), X0)
    out = []
    for m in meas:
        st, cmd, tel = step.step(st, m)
        out.append((cmd, tel))
    return out


@pytest.mark.parametrize("scene", sorted(SCENES))
@pytest.mark.parametrize("name", ESTIMATORS)
def test_compiled_cycle_equals_the_python_stages(name: str, scene: str) -> None:
    fast, ref = _pair(name, controlled=True, scene=SCENES[scene])
    meas = _measurements(fast)
    a, b = _run(fast, meas), _run(ref, meas)
    for k, ((ca, ta), (cb, tb)) in enumerate(zip(a, b, strict=True)):
        assert ca == cb, f"sample {k}: command {ca} != {cb}"
        for f in ta._fields:
            assert getattr(ta, f) == getattr(tb, f), f"sample {k}: {f} {getattr(ta, f)} != {getattr(tb, f)}"
    # the wobble presses into every surface with the joint-state estimators' estimate; the paper
    # observers' smaller one reaches the wall and the profile's forces
    braked = sum(any(c != 0.0 for c in cmd.current) for cmd, _ in a)
    if scene != "none" and (name not in OBSERVERS or scene in ("wall", "profile", "viscous")):
        assert braked >= 20, f"the run must exercise the brakes ({braked} braked samples)"


@pytest.mark.parametrize("name", ESTIMATORS)
def test_uncontrolled_and_sensor_input_equal_too(name: str) -> None:
    for kw in (dict(controlled=False), dict(controlled=True, user_force="sensor",
                                            scene=SCENES["wall"])):
        fast, ref = _pair(name, **kw)
        meas = _measurements(fast, 400)
        for (ca, ta), (cb, tb) in zip(_run(fast, meas), _run(ref, meas), strict=True):
            assert ca == cb and ta == tb


@pytest.mark.parametrize("name", OBSERVERS)
def test_the_observers_with_ideal_sensing_equal_too(name: str) -> None:
    """No velocity filter: the measurement carries θ̇ (the paper's sensing)."""
    for kw in (dict(controlled=False), dict(controlled=True, scene=SCENES["sphere"])):
        fast, ref = _pair(name, velocity=None, **kw)
        meas = _measurements(fast, 400, ideal=True)
        for (ca, ta), (cb, tb) in zip(_run(fast, meas), _run(ref, meas), strict=True):
            assert ca == cb and ta == tb


def test_the_decoded_state_is_the_python_stages_state() -> None:
    """``state.obs`` of the compiled path reads as the reference's (tools read the IMM's modes)."""
    fast = build_step(PAPER, "auto", bits=14, controlled=True, scene=SCENES["wall"])
    ref = type(fast)(fast.params, fast.estimator, controller=fast.controller, scene=fast.scene,
                     brake_map=fast.brake_map, compiled=False)
    meas = _measurements(fast, 300)
    sa, sb = fast.initial_state(meas[0], X0), ref.initial_state(meas[0], X0)
    for m in meas[1:]:
        sa, _, _ = fast.step(sa, m)
        sb, _, _ = ref.step(sb, m)
    oa, ob = sa.obs, sb.obs
    assert oa.hist == ob.hist and oa.still_for == ob.still_for
    np.testing.assert_array_equal(oa.inner.buf, ob.inner.buf)
    np.testing.assert_array_equal(oa.inner.age, ob.inner.age)
    assert oa.inner.rate == ob.inner.rate and oa.inner.held_pre == ob.inner.held_pre
    assert (sa.x, sa.xdot, sa.t, sa.tau_applied) == (sb.x, sb.xdot, sb.t, sb.tau_applied)


def test_a_workspace_failure_raises_as_the_reference_does() -> None:
    from estimator.kinematics import WorkspaceError

    step = build_step(PAPER, "jkf", bits=14, controlled=True)
    st = step.initial_state(Measurement(0.0, step.kin.theta(*X0)), X0)
    with pytest.raises(WorkspaceError):
        step.step(st, Measurement(1e-3, (3.0, 3.0, 3.0)))


@pytest.mark.parametrize("s, est, ideal", [(4, "auto", False), (7, "jkf_brake", False),
                                           (1, "jkf", False), (4, "momentum", False), (2, "ndo", True),
                                           (4, "momentum_lead", True)])
def test_scenario_runs_equal(s: int, est: str, ideal: bool, monkeypatch) -> None:
    """A whole offline scenario (plant, hand, brakes) through both paths: the same arrays."""
    import estimator.assembly as assembly
    from estimator.control_step import ControlStep

    scn = paper_scenarios()[s]
    sensing = Sensing() if ideal else Sensing("encoder_kalman", 14)
    a = run_scenario(scn, est, sensing=sensing)

    made = []

    class Reference(ControlStep):
        def __init__(self, *args, **kw):
            super().__init__(*args, **{**kw, "compiled": False})
            made.append(self)

    monkeypatch.setattr(assembly, "ControlStep", Reference)
    b = run_scenario(scn, est, sensing=sensing)
    assert made and not any(m.compiled for m in made)
    for f in ("F_hat", "tau_cmd", "F_disp", "F_disp_true", "x", "theta_dot_hat"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
