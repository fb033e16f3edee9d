"""Properties of the force-approximation controller on random device states (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

from estimator import mat3
from estimator.dynamics import Dynamics
from estimator.force_approx import (
    STILL_EPS,
    ForceApproximation,
    displayed_force,
    output_error_pct,
    surface_weight,
    user_torque,
)
from estimator.kinematics import Kinematics, WorkspaceError
from estimator.params import PAPER

KIN = Kinematics(PAPER)
DYN = Dynamics(PAPER, KIN)
CTRL = ForceApproximation(PAPER)
TMAX = PAPER.brake_max_torque
SETTINGS = settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])

pos = st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(0.07, 0.16))
rate = st.one_of(st.just(0.0), st.floats(-STILL_EPS, STILL_EPS), st.floats(-8.0, 8.0))
force = st.tuples(*[st.floats(-10.0, 10.0)] * 3)
unit = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda v: math.hypot(*v) > 0.1)


def state(x, qd):
    try:
        KIN.check_pose(x)
        theta, J, _ = KIN.evaluate(x)
        return DYN.terms(theta, qd, x, J)
    except WorkspaceError:
        assume(False)


def weighted_cost(J, tau, F_d, S):
    S = np.array(S).reshape(3, 3)
    r = S @ (np.array(J).reshape(3, 3).T @ np.asarray(tau) - np.asarray(F_d))
    return float(r @ r)


@SETTINGS
@given(pos, st.tuples(rate, rate, rate), force, force)
def test_passive_bounded_and_never_worse_than_zero(x, qd, F_d, F_user):
    terms = state(x, qd)
    tu = user_torque(terms, F_user)
    tau = CTRL(terms, F_user, F_d, tu)
    for ti, wi in zip(tau, qd, strict=True):
        assert -TMAX <= ti <= TMAX
        if abs(wi) > STILL_EPS or wi == 0.0:
            assert ti * wi <= 0.0  # strictly passive outside the still band
        else:
            assert abs(ti * wi) <= STILL_EPS * TMAX  # bounded power inside it
    err = np.linalg.norm(np.array(displayed_force(terms.J, tau)) - np.array(F_d))
    assert err <= np.linalg.norm(F_d) * (1 + 1e-12) + 1e-15


@SETTINGS
@given(pos, st.tuples(rate, rate, rate), force, force)
def test_admissible_box_follows_motion_and_predicted_motion(x, qd, F_d, F_user):
    terms = state(x, qd)
    tu = user_torque(terms, F_user)
    lo, hi = CTRL.box(terms, tu)
    # prediction with brakes off, computed independently with numpy
    M = np.array(terms.M).reshape(3, 3)
    acc = np.linalg.solve(M, np.array(tu) - np.array(terms.Cqd) - np.array(terms.G))
    for i in range(3):
        w = qd[i] if abs(qd[i]) > STILL_EPS else acc[i]
        if abs(qd[i]) <= STILL_EPS and abs(acc[i]) <= CTRL.acc_eps * (1 + 1e-9):
            if abs(abs(acc[i]) - CTRL.acc_eps) > 1e-9 * CTRL.acc_eps:
                assert (lo[i], hi[i]) == (-TMAX, TMAX)
            continue
        if w > 0:
            assert (lo[i], hi[i]) == (-TMAX, 0.0)
        else:
            assert (lo[i], hi[i]) == (0.0, TMAX)


@SETTINGS
@given(pos, st.tuples(rate, rate, rate), force, force, unit, st.sampled_from([1.0, 1e2, 1e4]))
def test_optimal_in_the_displayable_set(x, qd, F_d, F_user, n, w):
    """Equal (in cost) to scipy's lsq_linear on the same box and weight."""
    terms = state(x, qd)
    tu = user_torque(terms, F_user)
    S = surface_weight(n, w)
    tau = CTRL(terms, F_user, F_d, tu, S)
    lo, hi = CTRL.box(terms, tu)
    A = np.array(S).reshape(3, 3) @ np.array(terms.J).reshape(3, 3).T
    b = np.array(S).reshape(3, 3) @ np.array(F_d)
    ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15, lsmr_tol=None).x
    c, c_ref = weighted_cost(terms.J, tau, F_d, S), weighted_cost(terms.J, ref, F_d, S)
    assert c <= c_ref * (1 + 1e-9) + 1e-12
    assert c <= float(b @ b) * (1 + 1e-12) + 1e-15
    np.testing.assert_allclose(tau, ref, atol=1e-10 * TMAX)


@SETTINGS
@given(pos, st.tuples(rate, rate, rate), force, force, unit)
def test_normal_weight_never_increases_the_normal_error(x, qd, F_d, F_user, n):
    """Penalty monotonicity: a larger normal weight gives a smaller (or equal) normal error."""
    terms = state(x, qd)
    tu = user_torque(terms, F_user)
    nu = np.array(n) / np.linalg.norm(n)

    def normal_err(w):
        tau = CTRL(terms, F_user, F_d, tu, surface_weight(n, w))
        return abs(nu @ (np.array(displayed_force(terms.J, tau)) - np.array(F_d)))

    e1, e2, e3 = normal_err(1.0), normal_err(1e2), normal_err(1e4)
    assert e2 <= e1 + 1e-7 and e3 <= e2 + 1e-7


def test_zero_desired_force_releases_the_brakes():
    terms = state((0.01, -0.02, 0.11), (0.5, 0.0, -0.3))
    assert CTRL(terms, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (0.01, 0.02, 0.03)) == (0.0, 0.0, 0.0)


def test_displayable_force_is_rendered_exactly():
    """All joints moving: any F_d = Jᵀτ with τ in the octant box is reproduced exactly."""
    rng = np.random.default_rng(7)
    for _ in range(100):
        x = (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.09, 0.13))
        qd = tuple(rng.choice([-1.0, 1.0], 3) * rng.uniform(0.1, 3.0, 3))
        terms = state(x, qd)
        tau_true = -np.sign(qd) * rng.uniform(0, TMAX, 3)
        F_d = tuple(np.array(terms.J).reshape(3, 3).T @ tau_true)
        tau = CTRL(terms, (0.0, 0.0, 0.0), F_d, (0.0, 0.0, 0.0))
        np.testing.assert_allclose(tau, tau_true, atol=1e-9)


def test_displayed_force_is_jacobian_transpose_times_torque():
    J = KIN.jacobian((0.01, 0.0, 0.12))
    tau = np.array([0.1, -0.2, 0.05])
    np.testing.assert_allclose(displayed_force(tuple(J.ravel()), tuple(tau)), J.T @ tau, rtol=1e-14)
    terms = state((0.01, 0.0, 0.12), (0.0, 0.0, 0.0))
    F = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(user_torque(terms, tuple(F)), np.linalg.solve(J.T, F), rtol=1e-10)


def test_surface_weight_is_normal_dominant():
    n = np.array([1.0, 2.0, -2.0])
    S = np.array(surface_weight(tuple(n), 1e4)).reshape(3, 3)
    u = n / 3.0
    np.testing.assert_allclose(S.T @ S, np.eye(3) + (1e4 - 1) * np.outer(u, u), atol=1e-9)
    with pytest.raises(ValueError, match="normal"):
        surface_weight((0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="weight"):
        surface_weight((0.0, 0.0, 1.0), -1.0)


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="eps"):
        ForceApproximation(PAPER, eps=-1.0)
    with pytest.raises(ValueError, match="dt"):
        ForceApproximation(PAPER, dt=0.0)


def test_output_error_pct_against_direct_formula():
    rng = np.random.default_rng(8)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    num = sum(math.dist(p, q) for p, q in zip(a, b, strict=True))
    den = sum(math.hypot(*q) for q in b)
    assert output_error_pct(a, b) == pytest.approx(100.0 * num / den, rel=1e-12)
    assert math.isnan(output_error_pct(a, np.zeros((50, 3))))
    with pytest.raises(ValueError, match="N×3"):
        output_error_pct(a, b[:10])


def test_controller_cost_is_small():
    """Very loose timing guard (machine is shared); the bench reports the real numbers."""
    import time

    terms = state((0.01, 0.0, 0.11), (0.3, 0.0, -0.2))
    args = (terms, (0.0, 0.0, 1.0), (1.0, 0.5, -2.0), (0.0, 0.01, 0.02))
    CTRL(*args)
    t0 = time.perf_counter()
    for _ in range(2000):
        CTRL(*args)
    assert (time.perf_counter() - t0) / 2000 < 1e-3
    assert mat3.norm(CTRL(*args)) > 0.0


def test_bench_runs_and_reports_percentiles():
    from argparse import Namespace

    from tools.bench.controller import run

    res = run(Namespace(calls=300, states=20, seed=1))
    c = res["controller"]
    assert c["calls"] == 300 and 0 < c["median_us"] <= c["p99_us"] <= c["max_us"]
    assert res["scipy_lsq_linear_bvls"]["calls"] == 300


def test_still_device_output_depends_on_the_user_force():
    """At rest only the user force says which way the joints will move (sensor vs estimate)."""
    terms = state((0.005, 0.01, 0.115), (0.0, 0.0, 0.0))
    F_d = (0.5, -1.0, 2.0)
    F = (1.0, 0.5, -3.0)
    F_neg = (-1.0, -0.5, 3.0)
    lo, hi = CTRL.box(terms, user_torque(terms, F))
    lo2, hi2 = CTRL.box(terms, user_torque(terms, F_neg))
    np.testing.assert_array_equal(lo, -np.array(hi2))  # mirrored boxes
    a = CTRL(terms, F, F_d, user_torque(terms, F))
    b = CTRL(terms, F_neg, F_d, user_torque(terms, F_neg))
    assert not np.allclose(displayed_force(terms.J, a), displayed_force(terms.J, b))
    # a hand that just holds the handle's weight (net push below a_ε in every joint) leaves
    # the brakes free to hold either way
    hold = np.array(terms.G) + np.array(user_torque(terms, (1e-6, 0.0, 0.0)))
    lo3, hi3 = CTRL.box(terms, tuple(hold))
    assert lo3 == (-TMAX,) * 3 and hi3 == (TMAX,) * 3
