"""Brakes released where the estimator is not sure of a joint's direction (jkf_brake's ``sign_doubt``):
the controller's ``free`` joints, ControlStep's wiring, and the rule against the rate belief."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear
from scipy.stats import norm

from estimator.control_step import ControlStep, Measurement
from estimator.force_approx import ForceApproximation, box_lsq, force_approx_kernel
from estimator.jump_kf import SURE_SIGN, JumpKF
from estimator.kinematics import Kinematics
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


def test_the_controller_passes_free_to_its_box():
    kin = Kinematics(P0)
    x = (0.01, -0.005, 0.115)
    J = tuple(map(float, kin.jacobian(x).ravel()))
    M = (1e-3, 0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0, 1e-3)
    qd, z3 = (0.5, -0.4, 0.3), (0.0, 0.0, 0.0)
    F_d = _inside(kin, x)
    args = (qd, J, M, z3, z3, z3, F_d, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), P0.brake_max_torque,
            2e-3, 2.0)
    full = force_approx_kernel(*args)
    assert all(t != 0.0 for t in full)  # every brake used without the release
    part = force_approx_kernel(*args, (True, False, False))
    assert part[0] == 0.0 and part[1:] != full[1:]  # the others re-optimised without joint 0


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
    z[3:6] = (3.0 * sigma, -4.5 * sigma, 0.5 * sigma)
    st = st._replace(z=z, P=P)
    doubt = brake.sign_doubt(st)
    for i in range(3):
        sure = max(norm.cdf(z[3 + i] / sigma), norm.sf(z[3 + i] / sigma))
        assert doubt[i] == (sure < (1.0 + SURE_SIGN) / 2.0)
    assert doubt == (True, False, True)
    assert JumpKF.tracking(P0.c_d, 14).sign_doubt(st) is None  # the other rules do not ask
    assert JumpKF.steady(P0.c_d, 14).sign_doubt(st) is None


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
    assert math.isclose(SURE_SIGN, 0.9999)


@pytest.mark.parametrize("sid", [4, 6])
def test_jkf_brake_with_release_halves_both_paper_errors(sid):
    """S4 and S6 (compensated), 14 bits: half the paper's direction AND magnitude error. Measured
    S4 2.93° / 3.66 % (paper 10.31° / 8.61 %), S6 5.10° / 5.41 % (paper 13.78° / 11.15 %); without
    the release 4.63° / 5.53 % and 5.73° / 6.37 %."""
    from estimator.metrics import table3
    from estimator.scenario import paper_scenarios
    from estimator.sensing import Sensing
    from tools.runner import run_scenario

    scn = paper_scenarios()[sid]
    r = run_scenario(scn, "jkf_brake", sensing=Sensing("encoder_kalman", encoder_bits=14),
                     compensated=sid == 6)
    m = table3(r.t, r.F_true, r.F_hat)
    assert m["mean_direction_error_deg"] < scn.paper.mean_direction_error_deg / 2, m
    assert m["mean_magnitude_error_pct"] < scn.paper.mean_magnitude_error_pct / 2, m
