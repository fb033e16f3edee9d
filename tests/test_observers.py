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
