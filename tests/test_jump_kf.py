"""The jump-detecting augmented Kalman filter (estimator/jump_kf.py) and the edge bound."""

import math

import numpy as np
import pytest

from estimator import mat3
from estimator.augmented_kf import AugmentedKF
from estimator.control_step import ControlStep, Measurement
from estimator.dynamics import Dynamics
from estimator.jump_kf import JumpKF
from estimator.kinematics import Kinematics
from estimator.metrics import table3
from estimator.observers import BrakeAwareEstimator
from estimator.params import PAPER
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.offline import run_scenario
from firmware_sim.operator import Operator
from firmware_sim.plant import Plant
from tools.report.edge_bound import edge_bound

P0 = PAPER.without_gravity()
S = paper_scenarios()


def _quantise(theta, bits):
    lsb = 2 * math.pi / 2**bits
    return tuple((math.floor(t / lsb) + 0.5) * lsb for t in theta)


def _terms(x=(0.01, -0.01, 0.115), qd=(0.3, -0.2, 0.1)):
    kin = Kinematics(P0)
    dyn = Dynamics(P0, kin)
    theta = kin.theta(*x)
    return dyn.terms(theta, qd, x, kin.jacobian_flat(x))


def test_without_a_detection_it_is_the_augmented_filter():
    """Threshold out of reach: the base filter is AugmentedKF's (itself checked against filterpy)."""
    jkf = JumpKF(P0.c_d, bits=14, tau_u=3e-4, a_m=5.0, alpha=1e-300, space="joint")
    akf = AugmentedKF(P0.c_d, bits=14, tau_u=3e-4, a_m=5.0)
    terms = _terms()
    sj, sa = jkf.init(terms), akf.init(terms)
    rng = np.random.default_rng(1)
    for _ in range(500):
        terms = terms._replace(theta=tuple(np.array(terms.theta) + rng.normal(scale=2e-4, size=3)))
        tau_a = tuple(rng.normal(scale=0.01, size=3))
        sj, dj = jkf.step(sj, terms, tau_a, 1e-3)
        sa, da = akf.step(sa, terms, tau_a, 1e-3)
        assert np.allclose(sj.z, sa.z, rtol=1e-10, atol=1e-13)
        assert np.allclose(sj.P, sa.P, rtol=1e-10, atol=1e-16)
    assert sj.jumps == 0


def _free_motion(F_of_t, bits, est, n):
    plant = Plant(P0, (0.0, 0.0, 0.11))
    op = Operator(F_of_t)
    step = ControlStep(P0, est)
    th, _ = plant.joint_state()
    st = step.initial_state(Measurement(0.0, _quantise(th, bits)))
    out = []
    for k in range(n):
        th, _ = plant.joint_state()
        st, cmd, tel = step.step(st, Measurement(k * 1e-3, _quantise(th, bits)))
        out.append(tel.F_hat)
        plant.step(1e-3, op, cmd.tau)
    return np.array(out), st


@pytest.mark.parametrize("order", [1, 2])
def test_converges_to_a_constant_torque_and_follows_a_step_within_a_few_samples(order):
    F1, F2 = np.array([0.3, -0.2, 0.6]), np.array([-0.4, 0.3, -0.5])
    est = JumpKF.steady(P0.c_d, 16) if order == 1 else JumpKF.tracking(P0.c_d, 16)
    Fh, st = _free_motion(lambda t: tuple(F1) if t < 0.3 - 1e-9 else tuple(F2), 16, est, 400)
    err = lambda a, b: np.linalg.norm(a - b, axis=1) / np.linalg.norm(b)  # noqa: E731
    tol = 0.04 if order == 1 else 0.12  # jkf_rate's faster torque model passes more noise
    assert err(Fh[200:300], F1).max() < tol  # steady
    # the change at sample 300 is invisible at 300, seen within a few samples, estimated soon after
    assert err(Fh[300:301], F2).min() > 1.0
    assert err(Fh[306:310], F2).max() < 0.3
    assert err(Fh[330:400], F2).max() < tol
    assert st.inner.jumps >= 1 if hasattr(st, "inner") else st.obs.jumps >= 1


def test_noise_free_encoders_match_the_ideal_momentum_observer():
    """24-bit (offline-only) angles, no θ̇: jkf_rate against the momentum observer fed the true θ̇.
    Stated tolerance: mean ‖ΔF̂‖ within 3 % of the mean force, and Table 3 means no worse than its by
    more than 0.7° and 1 %-point (measured: S1 0.3 %, 0.39° vs 0.33°; S2 2.0 %, 0.30° vs 0.94°)."""
    for sid in (1, 2):
        a = run_scenario(S[sid], "jkf_rate", sensing=Sensing("encoder_kalman", encoder_bits=24))
        b = run_scenario(S[sid], "momentum")
        diff = np.linalg.norm(a.F_hat - b.F_hat, axis=1).mean() / np.linalg.norm(b.F_true, axis=1).mean()
        assert diff < 0.03, (sid, diff)
        ma, mb = table3(a.t, a.F_true, a.F_hat), table3(b.t, b.F_true, b.F_hat)
        assert ma["mean_direction_error_deg"] < mb["mean_direction_error_deg"] + 0.7
        assert ma["mean_magnitude_error_pct"] < mb["mean_magnitude_error_pct"] + 1.0
        assert np.abs(a.theta_dot_hat[10:] - a.theta_dot[10:]).max() < 0.05  # and its own θ̇ is right


def test_edge_bound_is_a_lower_bound_and_shrinks_with_resolution():
    scn = S[1]
    delays, bounds = {}, {}
    for bits in (12, 14, 24):
        runs = [run_scenario(scn, est, sensing=Sensing("encoder_kalman", encoder_bits=bits))
                for est in ("jkf", "momentum")]
        b = edge_bound(runs[0])
        delays[bits], bounds[bits] = b["delays"], b["mean_direction_error_deg"]
        assert b["edges"] == 5
        for r in runs:  # no estimator beats it (each run against its own trajectory's bound)
            assert edge_bound(r)["mean_direction_error_deg"] <= table3(r.t, r.F_true, r.F_hat)[
                "mean_direction_error_deg"]
    assert delays[24] == [1] * 5  # noise-free: only the edge sample itself is unseen
    assert sum(delays[12]) > sum(delays[14]) >= sum(delays[24])
    assert bounds[12] > bounds[14] >= bounds[24] > 0
    # S1's edges are ±0.4 N reversals: each unseen sample costs 180° over 3000 samples
    assert bounds[24] == pytest.approx(5 * 180.0 / 3000, rel=1e-3)
    assert edge_bound(run_scenario(S[2], "momentum")) is None  # sines: no edges


def test_rejects_bad_parameters():
    with pytest.raises(ValueError, match="order"):
        JumpKF(P0.c_d, order=3)
    with pytest.raises(ValueError):
        JumpKF(P0.c_d, alpha=0.0)
    with pytest.raises(ValueError, match="space"):
        JumpKF(P0.c_d, space="cartesian")


def test_mat3_inverse_is_what_the_filter_uses():
    terms = _terms()
    Mi = np.array(mat3.inv(terms.M)).reshape(3, 3)
    assert np.allclose(Mi @ np.array(terms.M).reshape(3, 3), np.eye(3), atol=1e-9)


def test_daemon_config_builds_the_estimator_without_a_velocity_filter():
    from driver.config import ConfigError, parse_config
    from driver.daemon import build_step

    step = build_step(parse_config({"observer": {"kind": "jkf_rate"}, "scene": {"type": "none"}}))
    assert isinstance(step.observer, JumpKF) and step.velocity is None and step.observer.order == 2
    with pytest.raises(ConfigError, match="observer.gain"):
        parse_config({"observer": {"kind": "jkf", "gain": 1.0}})


def test_brake_torque_belief_is_the_mean_and_variance_of_the_signed_torque():
    """Against sampling: θ̇ ~ N(m, p), torque −u·sign(θ̇)."""
    from estimator.jump_kf import brake_torque_belief

    rng = np.random.default_rng(7)
    for u, m, p in ((0.1, 0.0, 1e-4), (0.05, 0.004, 1e-5), (0.2, -0.01, 4e-5), (0.1, 0.5, 1e-4)):
        v = rng.normal(m, math.sqrt(p), size=400_000)
        t = -u * np.sign(v)
        mean, var = brake_torque_belief(u, m, p)
        assert mean == pytest.approx(t.mean(), abs=4 * u / math.sqrt(len(v)) + 1e-12)
        assert var == pytest.approx(t.var(), abs=4 * u * u / math.sqrt(len(v)) + 1e-12)
    assert brake_torque_belief(0.1, 0.3, 1e-8) == (-0.1, 0.0)  # sure of the sign: −u·sign(m)


def test_brake_aware_filter_equals_a_sign_told_filter_where_the_sign_is_sure():
    """Joints moving far outside the rate's uncertainty: jkf_brake given the magnitudes is jkf_rate
    given the signed torque −u·sign(θ̇) (with jkf_brake's noise rule), step for step."""
    from estimator.jump_kf import BRAKE_ACCEL, BRAKE_SCALE

    brake = JumpKF.brake_aware(P0.c_d, 14)
    rate = JumpKF(P0.c_d, bits=14, tau_u=BRAKE_SCALE, a_m=BRAKE_ACCEL, order=2, space="joint")
    terms = _terms()
    st = rate.init(terms)
    z = st.z.copy()
    z[3:6] = (3.0, -2.0, 1.5)  # rad/s: the belief about the sign stays sure
    P = st.P.copy()
    P[3:6, 3:6] = np.eye(3) * 1e-6
    sb = sr = st._replace(z=z, P=P)
    u = (0.05, 0.08, 0.02)
    for k in range(50):
        th = np.array(terms.theta) + 1e-3 * z[3:6] * (k + 1)
        t = terms._replace(theta=tuple(_quantise(th, 14)))
        sb, db = brake.step(sb, t, u, 1e-3)
        sr, dr = rate.step(sr, t, tuple(-ui * np.sign(sr.z[3 + i]) for i, ui in enumerate(u)), 1e-3)
        assert np.allclose(sb.z, sr.z, rtol=1e-9, atol=1e-12) and np.allclose(db, dr, atol=1e-12)


def test_brake_aware_filter_does_better_where_brakes_hold_and_release_joints():
    """S4 and S6 (hysteresis compensated), 14 bits: the controller holds, releases and reverses
    joints. Measured S4 2.93° / 3.66 % against jkf_rate's 8.10° / 10.71 % (paper 10.31° / 8.61 %),
    S6 5.10° / 5.41 % against 8.41° / 10.13 % (paper 13.78° / 11.15 %), with the controller
    releasing the joints whose direction jkf_brake is not sure of (without the release 4.63° /
    5.53 % and 5.73° / 6.37 %: magnitude not halved)."""
    sens = Sensing("encoder_kalman", encoder_bits=14)
    for sid, gain in ((4, 0.7), (6, 0.8)):
        m = {est: table3(r.t, r.F_true, r.F_hat) for est in ("jkf_rate", "jkf_brake")
             for r in [run_scenario(S[sid], est, sensing=sens, compensated=sid == 6)]}
        for key in ("mean_direction_error_deg", "mean_magnitude_error_pct"):
            assert m["jkf_brake"][key] < gain * m["jkf_rate"][key], (sid, key, m)
        paper = S[sid].paper
        # half the paper's errors on both (the 2×)
        assert m["jkf_brake"]["mean_direction_error_deg"] < paper.mean_direction_error_deg / 2, (sid, m)
        assert m["jkf_brake"]["mean_magnitude_error_pct"] < paper.mean_magnitude_error_pct / 2, (sid, m)


def test_held_joints_are_those_whose_brake_sign_is_in_doubt():
    from estimator.jump_kf import HOLD_VARIANCE, brake_torque_belief

    brake = JumpKF.brake_aware(P0.c_d, 14)
    st = brake.init(_terms())
    P = st.P.copy()
    P[3:6, 3:6] = np.eye(3) * 1e-4  # σ = 0.01 rad/s
    z = st.z.copy()
    z[3:6] = (0.0, 0.03, 0.004)  # unknown sign, sure (3σ), a little doubtful
    st = st._replace(z=z, P=P)
    u = (0.05, 0.05, 0.05)
    held = brake.held(st, u)
    for i in range(3):  # the rule, from the belief's variance computed on its own
        var = brake_torque_belief(u[i], z[3 + i], P[3 + i, 3 + i])[1]
        assert held[i] == (var > HOLD_VARIANCE * u[i] ** 2)
    assert held == (True, False, True)
    assert brake.held(st, (0.0, 0.05, 0.0)) == (False, False, False)  # brake off: nothing held
    # jkf_rate says nothing of held joints: the guard uses its own rate test
    assert not isinstance(JumpKF.tracking(P0.c_d, 14), BrakeAwareEstimator)


def test_daemon_config_builds_the_brake_aware_filter_behind_the_guard():
    from driver.config import parse_config
    from driver.daemon import build_step
    from estimator.observers import StillJointGuard

    cfg = parse_config({"observer": {"kind": "jkf_brake"}, "scene": {"type": "profile", "scenario": 4}})
    step = build_step(cfg)
    assert isinstance(step.observer, StillJointGuard) and step.observer.name == "jkf_brake"
    assert cfg.gain() == step.observer.gain == JumpKF.brake_aware(P0.c_d, 14).gain  # its own rule's scale
    assert isinstance(step.observer.inner, JumpKF) and step.observer._held is not None
    assert step.brakes_in_model and step.controller is not None and step.velocity is None
