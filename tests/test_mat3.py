import numpy as np

from estimator import mat3


def test_mat3_matches_numpy():
    rng = np.random.default_rng(0)
    for _ in range(200):
        A = rng.normal(size=(3, 3))
        B = rng.normal(size=(3, 3))
        v = rng.normal(size=3)
        fa, fb, fv = tuple(A.ravel()), tuple(B.ravel()), tuple(v)
        assert np.allclose(mat3.matvec(fa, fv), A @ v)
        assert np.allclose(mat3.matTvec(fa, fv), A.T @ v)
        assert np.allclose(np.reshape(mat3.matmul(fa, fb), (3, 3)), A @ B)
        assert np.allclose(np.reshape(mat3.AtA(fa), (3, 3)), A.T @ A)
        assert np.isclose(mat3.det(fa), np.linalg.det(A))
        assert np.allclose(np.reshape(mat3.inv(fa), (3, 3)), np.linalg.inv(A), rtol=1e-8, atol=1e-8)
        assert np.allclose(mat3.solve(fa, fv), np.linalg.solve(A, v), rtol=1e-8, atol=1e-8)
        assert np.allclose(np.reshape(mat3.transpose(fa), (3, 3)), A.T)
        assert np.allclose(np.reshape(mat3.add_diag(fa, 2.5), (3, 3)), A + 2.5 * np.eye(3))


def test_solve_masked_matches_reduced_numpy_solve():
    rng = np.random.default_rng(1)
    for _ in range(100):
        A = rng.normal(size=(3, 3)) + 3 * np.eye(3)
        b = rng.normal(size=3)
        for mask in [(1, 0, 0), (0, 1, 1), (1, 0, 1), (1, 1, 1), (0, 0, 0)]:
            S = [i for i in range(3) if mask[i]]
            y = np.zeros(3)
            if S:
                y[S] = np.linalg.solve(A[np.ix_(S, S)], b[S])
            got = mat3.solve_masked(tuple(A.ravel()), tuple(b), *map(bool, mask))
            assert np.allclose(got, y)
