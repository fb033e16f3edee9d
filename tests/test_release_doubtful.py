"""Brakes released where the estimator is not sure of a joint's direction (jkf_brake's ``sign_doubt``):
the controller's ``free`` joints, ControlStep's wiring, and the rule against the rate belief."""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear
from scipy.stats import norm

from estimator.control_step import ControlStep, Measurement
from estimator.force_approx import ForceApproximation, admissible_box, box_lsq, force_approx_kernel
from estimator.jump_kf import SURE_SIGN, JumpKF
from estimator.kinematics import Kinematics
from estimator.observers import BrakeAwareEstimator, DirectionDoubt
from estimator.params import PAPER

P0 = PAPER.without_gravity()
BOXES = [(-1.0, 0.0), (0.0, 1.0), (-1.0, 1.0)]


def test_free_joints_get_zero_and_the_others_the_optimum_without_them():
    """Oracle: scipy's bounded least squares on the reduced problem (the free joints' columns
    removed), on device Jacobians and random boxes."""
    kin = Kinematics(P0)
    rng = np.random.default_rng(3)
    tmax = P0.brake_max_torque
    checked = 0
    for _ in range(300):
        x = (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.09, 0.14))
        A = kin.jacobian(x).T
        b = rng.normal(size=3) * 3.0
        kinds = [BOXES[k] for k in rng.integers(0, 3, 3)]
        lo = np.array([k[0] for k in kinds]) * tmax
        hi = np.array([k[1] for k in kinds]) * tmax
        free = tuple(bool(f) for f in rng.integers(0, 2, 3))
        flo = np.where(free, 0.0, lo)
        fhi = np.where(free, 0.0, hi)
        tau, _ = box_lsq(tuple(map(float, A.ravel())), tuple(map(float, b)), tuple(flo), tuple(fhi))
        tau = np.array(tau)
        keep = [i for i in range(3) if not free[i]]
        assert all(tau[i] == 0.0 for i in range(3) if free[i])
        if keep:
            ref = lsq_linear(A[:, keep], b, bounds=(lo[keep], hi[keep]), method="bvls", tol=1e-15).x
            np.testing.assert_allclose(tau[keep], ref, atol=1e-9)
            checked += 1
    assert checked > 200


def test_the_kernel_releases_free_joints_in_its_own_box():
    """force_approx_kernel with ``free``: zero on the free joints, the others scipy's bounded least
    squares over the columns left, within the admissible box the kernel itself computes."""
    kin = Kinematics(P0)
    rng = np.random.default_rng(4)
    M = (1e-3, 0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0, 1e-3)
    z3 = (0.0, 0.0, 0.0)
    eye = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    tmax = P0.brake_max_torque
    for _ in range(200):
        x = (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.09, 0.14))
        A = kin.jacobian(x).T
        J = tuple(map(float, kin.jacobian(x).ravel()))
        qd = tuple(float(v) for v in rng.choice([-0.5, 0.5], 3))
        F_d = tuple(float(f) for f in rng.normal(size=3) * 3.0)
        free = tuple(bool(f) for f in rng.integers(0, 2, 3))
        args = (qd, J, M, z3, z3, z3, F_d, eye, tmax, 2e-3, 2.0)
        lo, hi = admissible_box(qd, M, z3, z3, z3, tmax, 2e-3, 2.0)
        tau = np.array(force_approx_kernel(*args, free))
        keep = [i for i in range(3) if not free[i]]
        assert all(tau[i] == 0.0 for i in range(3) if free[i])
        if keep:
            ref = lsq_linear(A[:, keep], np.array(F_d), bounds=(np.array(lo)[keep], np.array(hi)[keep]),
                             method="bvls", tol=1e-15).x
            np.testing.assert_allclose(tau[keep], ref, atol=1e-9)
        if not any(free):
            assert tuple(tau) == force_approx_kernel(*args)  # the default: nothing released


def test_sign_doubt_is_the_rate_belief_below_sure_sign():
    """The rule against the normal CDF computed on its own: sure means P(direction) ≥ (1 + SURE_SIGN)/2."""
    brake = JumpKF.brake_aware(P0.c_d, 14)
    kin = Kinematics(P0)
    from estimator.dynamics import Dynamics

    x = (0.01, -0.01, 0.115)
    terms = Dynamics(P0, kin).terms(kin.theta(*x), (0.0, 0.0, 0.0), x, kin.jacobian_flat(x))
    st = brake.init(terms)
    sigma = 0.01
    P = st.P.copy()
    P[3:6, 3:6] = np.eye(3) * sigma**2
    z = st.z.copy()
    for rates, want in (((3.0, -4.5, 0.5), (True, False, True)),
                        ((3.85, -3.95, 3.95), (True, False, False))):  # either side of 3.89 σ
        z[3:6] = np.array(rates) * sigma
        st = st._replace(z=z, P=P)
        doubt = brake.sign_doubt(st)
        for i in range(3):
            sure = max(norm.cdf(z[3 + i] / sigma), norm.sf(z[3 + i] / sigma))
            assert doubt[i] == (sure < (1.0 + SURE_SIGN) / 2.0)
        assert doubt == want
    # the other rules do not ask for a release
    assert not isinstance(JumpKF.tracking(P0.c_d, 14), DirectionDoubt)
    assert not isinstance(JumpKF.steady(P0.c_d, 14), DirectionDoubt)
    assert isinstance(brake, DirectionDoubt) and isinstance(brake, BrakeAwareEstimator)


class _Told:
    """A joint-state estimator that reports a fixed rate and fixed doubtful joints."""

    name = "told"
    gain = 0.0

    def __init__(self, doubt):
        self.doubt = doubt

    def init(self, terms):
        return 0

    def step(self, state, terms, tau_a, dt):
        return state + 1, (0.02, -0.01, 0.03)

    def rate(self, state):
        return (0.5, -0.4, 0.3)

    def sign_doubt(self, state):
        return self.doubt


def _inside(kin, x):
    """A desired force the brakes display exactly with every joint braking (rates +, −, +)."""
    tau = np.array([-0.3, 0.3, -0.3]) * P0.brake_max_torque
    return tuple(float(f) for f in kin.jacobian(x).T @ tau)


def _run(controller, doubt):
    kin = Kinematics(P0)
    x = (0.01, -0.005, 0.115)
    step = ControlStep(P0, _Told(doubt), controller=controller)
    meas = Measurement(0.0, kin.theta(*x))
    st = step.initial_state(meas, x)
    _, cmd, _ = step.step(st, Measurement(1e-3, kin.theta(*x)), _inside(kin, x))
    return cmd.tau


def test_control_step_releases_the_doubtful_joints_for_any_controller():
    ctrl = ForceApproximation(P0)
    sure = _run(ctrl, (False, False, False))
    assert all(t != 0.0 for t in sure)
    released = _run(ctrl, (False, True, False))
    assert released[1] == 0.0 and released[0] != 0.0 and released[2] != 0.0

    def own(terms, F_user, F_d, tau_user, S=None):  # a user's controller without ``free``
        return (-0.01, 0.02, -0.03)

    assert _run(own, (True, False, True)) == (0.0, 0.02, 0.0)
    assert _run(own, (False, False, False)) == (-0.01, 0.02, -0.03)

    class Opaque:  # a callable whose signature cannot be read
        __signature__ = "not a signature"

        def __call__(self, *a):
            return (-0.01, 0.02, -0.03)

    assert _run(Opaque(), (True, False, False)) == (0.0, 0.02, -0.03)

    def positional(terms, F_user, F_d, tau_user, S=None, free=None, /):  # cannot take free=
        return (-0.01, 0.02, -0.03)

    assert _run(positional, (False, False, True)) == (-0.01, 0.02, 0.0)


def test_the_force_sensor_run_releases_the_same_joints():
    """With a force reading the controller also runs on the true force (the telemetry's alternative
    output): the same joints are released there."""
    kin = Kinematics(P0)
    x = (0.01, -0.005, 0.115)
    F_d = _inside(kin, x)
    for user_force in ("observer", "sensor"):
        step = ControlStep(P0, _Told((False, True, False)), controller=ForceApproximation(P0),
                           user_force=user_force)
        st = step.initial_state(Measurement(0.0, kin.theta(*x), force=(1.0, 0.0, 0.0)), x)
        _, cmd, tel = step.step(st, Measurement(1e-3, kin.theta(*x), force=(1.0, 0.0, 0.0)), F_d)
        assert cmd.tau[1] == 0.0 and cmd.tau[0] != 0.0
        J = kin.jacobian(x)
        alt = np.linalg.solve(J.T, np.array(tel.F_disp_alt))  # the alternative run's torques
        assert abs(alt[1]) < 1e-12 and abs(alt[0]) > 1e-6
