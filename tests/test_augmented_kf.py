"""The augmented-state Kalman filter (joint angles, rates, user torque) for encoder sensing."""

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from estimator import mat3
from estimator.augmented_kf import AugmentedKF, transition
from estimator.control_step import ControlStep, Measurement
from estimator.dynamics import Dynamics
from estimator.kinematics import Kinematics
from estimator.params import PAPER
from firmware_sim.operator import Operator
from firmware_sim.plant import Plant

P0 = PAPER.without_gravity()


def _quantise(theta, bits):
    lsb = 2 * math.pi / 2**bits
    return tuple((math.floor(t / lsb) + 0.5) * lsb for t in theta)


def test_compiled_update_equals_filterpy():
    kin = Kinematics(P0)
    dyn = Dynamics(P0, kin)
    akf = AugmentedKF(P0.c_d, bits=14)
    rng = np.random.default_rng(0)
    x = (0.01, -0.01, 0.115)
    theta = kin.theta(*x)
    terms = dyn.terms(theta, (0.3, -0.2, 0.1), x, kin.jacobian_flat(x))
    st = akf.init(terms)
    kf = KalmanFilter(dim_x=9, dim_z=3)
    kf.x = st.z.copy()
    kf.P = st.P.copy()
    kf.H = np.hstack([np.eye(3), np.zeros((3, 6))])
    kf.R = akf.R
    kf.Q = akf.Q
    Mi = np.reshape(mat3.inv(terms.M), (3, 3))
    dt = 1e-3
    for _ in range(2000):
        tau_a = tuple(rng.normal(scale=0.01, size=3))
        y = np.array(theta) + rng.normal(scale=1e-4, size=3)
        terms = terms._replace(theta=tuple(y))
        # the filter's nonlinear prediction, given to filterpy as F z + u
        z = kf.x
        a = Mi @ (np.array(tau_a) + z[6:9] - np.array(terms.Cqd) - np.array(terms.G))
        zp = z.copy()
        zp[0:3] += dt * z[3:6] + 0.5 * dt * dt * a
        zp[3:6] += dt * a
        F = transition(Mi, P0.c_d, dt)
        kf.predict(u=zp - F @ z, B=np.eye(9), F=F)
        kf.update(y)
        st, tau_hat = akf.step(st, terms, tau_a, dt)
        assert np.allclose(st.z, kf.x, rtol=1e-9, atol=1e-12)
        assert np.allclose(st.P, kf.P, rtol=1e-9, atol=1e-15)
        assert np.allclose(tau_hat, kf.x[6:9], rtol=1e-9, atol=1e-12)


def test_converges_to_a_constant_user_torque_from_encoder_angles():
    F = (0.3, -0.2, 0.6)
    plant = Plant(P0, (0.0, 0.0, 0.11))
    op = Operator(lambda t: F)
    # fine encoders: the model part alone; a_m = 100 rad/s² covers the one-step prediction's error
    step = ControlStep(P0, AugmentedKF(P0.c_d, bits=24, a_m=100.0))
    th, _ = plant.joint_state()
    st = step.initial_state(Measurement(0.0, _quantise(th, 24)))
    err = []
    for k in range(300):
        th, qd = plant.joint_state()
        st, cmd, tel = step.step(st, Measurement(k * 1e-3, _quantise(th, 24)))
        err.append(np.linalg.norm(np.array(tel.F_hat) - F) / np.linalg.norm(F))
        plant.step(1e-3, op, cmd.tau)
        if k == 299:
            assert np.allclose(tel.theta_dot, qd, atol=1e-3)  # and it tracks the true rates
    err = np.array(err)
    assert err[0] > 0.5
    assert err[100:].max() < 0.02  # within 2 % after 0.1 s (drift of J⁻ᵀF while it moves)
