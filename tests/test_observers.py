import numpy as np
import pytest

from estimator.control_step import ControlStep, Measurement
from estimator.observers import NDO, MomentumObserver, make_observer
from estimator.params import PAPER
from firmware_sim.operator import Operator
from firmware_sim.plant import Plant

F_CONST = (0.3, -0.2, 0.6)


NO_GRAVITY = PAPER.without_gravity()


def _run_constant_force(observer, T=0.3, params=NO_GRAVITY, F=F_CONST):
    plant = Plant(params, (0.0, 0.0, 0.11))
    op = Operator(lambda t: F)
    step = ControlStep(params, observer)
    th, qd = plant.joint_state()
    state = step.initial_state(Measurement(0.0, th, qd))
    t_out, F_hat = [], []
    for k in range(int(T / 1e-3)):
        th, qd = plant.joint_state()
        state, cmd, tel = step.step(state, Measurement(k * 1e-3, th, qd))
        t_out.append(k * 1e-3)
        F_hat.append(tel.F_hat)
        plant.step(1e-3, op, cmd.tau)
    return np.array(t_out), np.array(F_hat)


# In free motion a constant hand force accelerates the handle, so the joint torque J⁻ᵀF it
# produces drifts as the pose changes; after the transient the error is the observer's lag on
# that drift (≈ |dτ/dt| / bandwidth), hence the looser bounds for the slow gains.
@pytest.mark.parametrize(
    "observer, settle_s, tol",
    [
        # momentum: first-order ṙ = K(τ − r), 5 time constants at K = 100 1/s is 50 ms
        (MomentumObserver(100.0, PAPER.c_d), 0.06, 0.02),
        (MomentumObserver(5000.0, PAPER.c_d), 0.005, 0.005),
        # NDO c = 0.02: slowest error pole ≈ 43 rad/s at home, 5 τ ≈ 0.12 s
        (NDO(0.02), 0.15, 0.05),
        (NDO(0.4), 0.02, 0.01),
    ],
    ids=["momentum-100", "momentum-5000", "ndo-0.02", "ndo-0.4"],
)
def test_observer_converges_to_constant_force(observer, settle_s, tol):
    t, F_hat = _run_constant_force(observer)
    err = np.linalg.norm(F_hat - F_CONST, axis=1) / np.linalg.norm(F_CONST)
    assert err[0] > 0.5  # starts from zero: the test is not trivially satisfied
    assert err[t >= settle_s].max() < tol


def test_observers_see_gravity_model_not_as_user_force():
    p = PAPER  # gravity on: the model's G must cancel, the estimate is the hand force only
    t, F_hat = _run_constant_force(MomentumObserver(500.0, p.c_d), params=p, F=(0.2, 0.1, 0.5))
    assert np.allclose(F_hat[t > 0.05], (0.2, 0.1, 0.5), atol=0.01)


def test_implicit_ndo_stays_bounded_at_gains_where_forward_euler_diverges():
    t, F_hat = _run_constant_force(NDO(5.0), T=0.2)
    assert np.isfinite(F_hat).all()
    assert np.allclose(F_hat[-50:], F_CONST, atol=5e-3)


def test_gain_validation_and_names():
    with pytest.raises(ValueError, match="gain"):
        NDO(0.0)
    with pytest.raises(ValueError, match="gain"):
        MomentumObserver(-1.0, 0.01)
    with pytest.raises(ValueError, match="unknown observer"):
        make_observer("kalman?", 1.0, 0.01)


def _terms(qd):
    from estimator.dynamics import JointTerms

    eye = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    z = (0.0, 0.0, 0.0)
    return JointTerms(tuple(qd), eye, eye, eye, z, z, z)


def test_the_lead_observer_follows_its_error_recurrence_a_half_sample_ahead():
    """M = I, no model terms, c_d = 0: p = θ̇, and the observer's output must be the recurrence
    r_k = u_k + ½ r_{k−1} − ½ r_{k−2} of the interval-averaged input u_k = (p_k − p_{k−1}) / dt,
    computed here independently. Its DC gain is 1, and at low frequency it leads by half a sample:
    for u a sampled sine, r_k ≈ u(t_k + dt/2)."""
    from estimator.observers import MomentumLeadObserver

    dt = 1e-3
    rng = np.random.default_rng(3)
    u = rng.normal(size=(400, 3))
    p = np.vstack([np.zeros(3), np.cumsum(u * dt, axis=0)])  # p_0 = 0, p_k − p_{k−1} = dt u_k
    obs = MomentumLeadObserver(dt, 0.0)
    st = obs.init(_terms(p[0]))
    want = np.zeros((len(u) + 2, 3))
    for k in range(1, len(p)):
        st, r = obs.step(st, _terms(p[k]), (0.0, 0.0, 0.0), dt)
        want[k + 1] = u[k - 1] + 0.5 * want[k] - 0.5 * want[k - 1]
        np.testing.assert_allclose(r, want[k + 1], atol=1e-9)
    # a slow sine, averaged over each interval (centred half a sample early): no lag left
    w = 2 * np.pi * 5.0
    t = np.arange(1, 2001) * dt
    u_avg = (np.cos(w * (t - dt)) - np.cos(w * t)) / (w * dt)  # exact interval mean of sin(w t)
    p = np.concatenate([[0.0], np.cumsum(u_avg * dt)])
    st = obs.init(_terms((p[0],) * 3))
    out = []
    for k in range(1, len(p)):
        st, r = obs.step(st, _terms((p[k],) * 3), (0.0, 0.0, 0.0), dt)
        out.append(r[0])
    err_lead = np.abs(np.array(out[500:]) - np.sin(w * t[500:])).max()
    err_lag = np.abs(u_avg[500:] - np.sin(w * t[500:])).max()  # the interval average itself
    assert err_lead < 0.05 * err_lag


def test_with_ideal_sensing_the_lead_reaches_s2_below_a_tenth_of_a_degree():
    from estimator.metrics import table3
    from estimator.scenario import paper_scenarios
    from firmware_sim.offline import run_scenario

    s2 = paper_scenarios()[2]
    lead = table3(*(lambda r: (r.t, r.F_true, r.F_hat))(run_scenario(s2, "momentum_lead")))
    implicit = table3(*(lambda r: (r.t, r.F_true, r.F_hat))(run_scenario(s2, "momentum")))
    assert lead["mean_direction_error_deg"] <= 0.10 < implicit["mean_direction_error_deg"]
