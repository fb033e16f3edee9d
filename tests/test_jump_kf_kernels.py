"""jkf's hand-written small-matrix kernels (estimator/jump_kf.py) against numpy's general routines."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.jump_kf import _inv3, _joseph_into, _quad3, _sandwich, _sparse_rows


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T + 0.1 * np.eye(n)


@pytest.mark.parametrize("seed", range(20))
def test_inverse_and_quadratic_form_equal_lapack(seed: int) -> None:
    rng = np.random.default_rng(seed)
    C = _spd(rng, 3) * 10.0 ** rng.uniform(-8, 2)  # the GLR's C spans many decades
    v = rng.normal(size=3)
    Ci = np.linalg.inv(C)
    np.testing.assert_allclose(_inv3(C), Ci, rtol=1e-9, atol=0)
    assert _quad3(C, v) == pytest.approx(v @ np.linalg.solve(C, v), rel=1e-9)
    G = rng.normal(size=(3, 3))  # not symmetric: the inverse must not assume it
    np.testing.assert_allclose(_inv3(G) @ G, np.eye(3), atol=1e-9)


@pytest.mark.parametrize("n", [9, 12])
def test_sandwich_and_joseph_equal_the_dense_products(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(10):
        F = np.eye(n)
        F[rng.integers(0, n, 3 * n), rng.integers(0, n, 3 * n)] = rng.normal(size=3 * n)  # sparse
        P = _spd(rng, n)
        np.testing.assert_allclose(_sandwich(F, P, *_sparse_rows(F)), F @ P @ F.T, rtol=1e-12, atol=1e-12)
        R = np.diag(rng.uniform(0.1, 1.0, 3))
        S = P[:3, :3] + R
        K = P[:, :3] @ np.linalg.inv(S)
        IKH = np.eye(n)
        IKH[:, :3] -= K
        dense = IKH @ P @ IKH.T + K @ R @ K.T
        got = np.full((n, n), np.nan)  # every entry must be written
        _joseph_into(P, K, S, got)
        np.testing.assert_allclose(got, dense, rtol=1e-9, atol=1e-12)
        assert np.array_equal(got, got.T)
