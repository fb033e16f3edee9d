"""The exact 3-variable box-constrained least squares against scipy and brute force."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from estimator.force_approx import box_lsq
from estimator.kinematics import Kinematics, WorkspaceError
from estimator.params import PAPER

BOX_KINDS = [(-1.0, 0.0), (0.0, 1.0), (-1.0, 1.0)]  # sliding +, sliding −, still


def random_box(rng, tmax=1.0):
    kinds = [BOX_KINDS[k] for k in rng.integers(0, 3, 3)]
    lo = np.array([k[0] for k in kinds]) * tmax
    hi = np.array([k[1] for k in kinds]) * tmax
    return lo, hi


def solve(A, b, lo, hi):
    tau, cost = box_lsq(tuple(map(float, A.ravel())), tuple(map(float, b)), tuple(map(float, lo)),
                        tuple(map(float, hi)))
    return np.array(tau), cost


def oracle(A, b, lo, hi):
    return lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15, lsmr_tol=None).x


def cost_of(A, b, t):
    r = A @ t - b
    return float(r @ r)


def kkt_violation(A, b, lo, hi, t):
    """Largest violation of the box KKT conditions of ½‖At − b‖² (independent certificate)."""
    g = A.T @ (A @ t - b)
    scale = max(1.0, float(np.abs(A.T @ b).max()))
    v = 0.0
    for i in range(3):
        at_lo = t[i] <= lo[i] + 1e-12
        at_hi = t[i] >= hi[i] - 1e-12
        if at_lo and at_hi:
            continue
        if at_lo:
            v = max(v, -g[i])
        elif at_hi:
            v = max(v, g[i])
        else:
            v = max(v, abs(g[i]))
    return v / scale


def test_matches_lsq_linear_on_random_problems():
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(1500):
        A = rng.normal(size=(3, 3)) * rng.uniform(0.1, 20.0)
        b = rng.normal(size=3) * rng.uniform(0.1, 10.0)
        lo, hi = random_box(rng, rng.uniform(0.05, 2.0))
        if np.linalg.cond(A) > 1e4:
            continue  # unique minimiser needed to compare the argument
        t, c = solve(A, b, lo, hi)
        x = oracle(A, b, lo, hi)
        scale = max(np.abs(hi - lo).max(), 1e-12)
        worst = max(worst, float(np.abs(t - x).max() / scale))
        assert c == pytest.approx(cost_of(A, b, t), rel=1e-12, abs=1e-15)
        assert c <= cost_of(A, b, x) * (1 + 1e-10) + 1e-14
    assert worst < 1e-8


def test_matches_lsq_linear_on_device_jacobians():
    """A = Jᵀ at reachable poses, the torque scale of the brakes, forces of a few newtons."""
    kin = Kinematics(PAPER)
    rng = np.random.default_rng(1)
    n = 0
    while n < 400:
        x = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.07, 0.16))
        try:
            kin.check_pose(x)
        except WorkspaceError:
            continue
        A = kin.jacobian(x).T
        b = rng.normal(size=3) * 3.0
        lo, hi = random_box(rng, PAPER.brake_max_torque)
        t, _ = solve(A, b, lo, hi)
        np.testing.assert_allclose(t, oracle(A, b, lo, hi), atol=1e-10)
        n += 1


def test_optimal_against_dense_grid_and_kkt():
    rng = np.random.default_rng(2)
    g = np.linspace(0.0, 1.0, 41)
    for _ in range(60):
        A = rng.normal(size=(3, 3))
        b = rng.normal(size=3) * 2.0
        lo, hi = random_box(rng)
        pts = np.stack(np.meshgrid(*[lo[i] + g * (hi[i] - lo[i]) for i in range(3)],
                                   indexing="ij"), -1).reshape(-1, 3)
        grid_min = float((((pts @ A.T) - b) ** 2).sum(1).min())
        t, c = solve(A, b, lo, hi)
        assert c <= grid_min + 1e-12
        assert kkt_violation(A, b, lo, hi, t) < 1e-9


def test_optimal_against_vertex_edge_face_enumeration():
    """Brute force over the box's faces with scipy's unconstrained lstsq on each face."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        A = rng.normal(size=(3, 3))
        b = rng.normal(size=3) * 3.0
        lo, hi = random_box(rng)
        best = math.inf
        for pattern in itertools.product((0, 1, 2), repeat=3):
            free = [i for i in range(3) if pattern[i] == 2]
            fixed = np.array([lo[i] if pattern[i] == 0 else hi[i] if pattern[i] == 1 else 0.0
                              for i in range(3)])
            t = fixed.copy()
            if free:
                t[free] = np.linalg.lstsq(A[:, free], b - A @ fixed, rcond=None)[0]
            if np.all(t >= lo - 1e-12) and np.all(t <= hi + 1e-12):
                best = min(best, cost_of(A, b, np.clip(t, lo, hi)))
        _, c = solve(A, b, lo, hi)
        assert c == pytest.approx(best, rel=1e-9, abs=1e-13)


def test_outputs_within_bounds_and_never_worse_than_zero():
    rng = np.random.default_rng(4)
    for _ in range(2000):
        A = rng.normal(size=(3, 3)) * 10.0
        b = rng.normal(size=3) * 5.0
        lo, hi = random_box(rng, 0.25)
        t, c = solve(A, b, lo, hi)
        assert np.all(t >= lo) and np.all(t <= hi)  # exact, no tolerance
        assert c <= float(b @ b) * (1 + 1e-12)


def test_rank_deficient_matrix_still_optimal():
    rng = np.random.default_rng(5)
    for _ in range(200):
        A = rng.normal(size=(3, 3))
        A[:, 2] = A[:, 0] * rng.uniform(-2, 2) + A[:, 1] * rng.uniform(-2, 2)  # rank 2
        b = rng.normal(size=3)
        lo, hi = random_box(rng)
        t, c = solve(A, b, lo, hi)
        x = oracle(A, b, lo, hi)
        assert c <= cost_of(A, b, x) + 1e-10
        assert np.all(t >= lo) and np.all(t <= hi)


def test_degenerate_inputs_release_the_brakes():
    A = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    # zero torque range: the only feasible point is 0
    t, _ = box_lsq(A, (1.0, -2.0, 3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert t == (0.0, 0.0, 0.0)
    # a non-finite desired force gives no finite candidate: brakes released
    t, _ = box_lsq(A, (math.nan, 0.0, 0.0), (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
    assert t == (0.0, 0.0, 0.0)
    # zero matrix: every τ in the box is optimal; a feasible one is returned
    t, c = box_lsq((0.0,) * 9, (1.0, 1.0, 1.0), (-1.0, 0.0, -1.0), (0.0, 1.0, 1.0))
    assert c == pytest.approx(3.0)
    assert -1.0 <= t[0] <= 0.0 and 0.0 <= t[1] <= 1.0
