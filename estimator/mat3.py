"""3×3 linear algebra on flat row-major 9-tuples of floats, compiled with numba.

The 1 kHz loop works on 3-vectors and 3×3 matrices. numpy's per-call overhead (≈1–5 µs for
``solve`` or ``inv`` on a 3×3) dominates at that size, so the hot path uses these scalar helpers,
usable both from Python and from other compiled kernels; ``tests/test_mat3.py`` checks them
against numpy. Public APIs convert to numpy at the edges.
"""

from __future__ import annotations

from collections.abc import Sequence

from ._jit import njit

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)
Mat3 = tuple[float, float, float, float, float, float, float, float, float]


@njit
def matvec(A: Sequence[float], v: Sequence[float]) -> Vec3:
    return (
        A[0] * v[0] + A[1] * v[1] + A[2] * v[2],
        A[3] * v[0] + A[4] * v[1] + A[5] * v[2],
        A[6] * v[0] + A[7] * v[1] + A[8] * v[2],
    )


@njit
def matTvec(A: Sequence[float], v: Sequence[float]) -> Vec3:
    """Aᵀ v."""
    return (
        A[0] * v[0] + A[3] * v[1] + A[6] * v[2],
        A[1] * v[0] + A[4] * v[1] + A[7] * v[2],
        A[2] * v[0] + A[5] * v[1] + A[8] * v[2],
    )


@njit
def matmul(A: Sequence[float], B: Sequence[float]) -> Mat3:
    return (
        A[0] * B[0] + A[1] * B[3] + A[2] * B[6],
        A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
        A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[3] + A[5] * B[6],
        A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
        A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[3] + A[8] * B[6],
        A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
        A[6] * B[2] + A[7] * B[5] + A[8] * B[8],
    )


@njit
def transpose(A: Sequence[float]) -> Mat3:
    return (A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8])


@njit
def AtA(A: Sequence[float]) -> Mat3:
    """Aᵀ A (symmetric)."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    s00 = a0 * a0 + a3 * a3 + a6 * a6
    s01 = a0 * a1 + a3 * a4 + a6 * a7
    s02 = a0 * a2 + a3 * a5 + a6 * a8
    s11 = a1 * a1 + a4 * a4 + a7 * a7
    s12 = a1 * a2 + a4 * a5 + a7 * a8
    s22 = a2 * a2 + a5 * a5 + a8 * a8
    return (s00, s01, s02, s01, s11, s12, s02, s12, s22)


@njit
def det(A: Sequence[float]) -> float:
    return (
        A[0] * (A[4] * A[8] - A[5] * A[7])
        - A[1] * (A[3] * A[8] - A[5] * A[6])
        + A[2] * (A[3] * A[7] - A[4] * A[6])
    )


@njit
def inv(A: Sequence[float]) -> Mat3:
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    c0 = a4 * a8 - a5 * a7
    c1 = a5 * a6 - a3 * a8
    c2 = a3 * a7 - a4 * a6
    dt = a0 * c0 + a1 * c1 + a2 * c2
    k = 1.0 / dt  # a singular matrix gives inf/nan entries; callers check
    return (
        c0 * k,
        (a2 * a7 - a1 * a8) * k,
        (a1 * a5 - a2 * a4) * k,
        c1 * k,
        (a0 * a8 - a2 * a6) * k,
        (a2 * a3 - a0 * a5) * k,
        c2 * k,
        (a1 * a6 - a0 * a7) * k,
        (a0 * a4 - a1 * a3) * k,
    )


@njit
def solve(A: Sequence[float], b: Sequence[float]) -> Vec3:
    return matvec(inv(A), b)


@njit
def scale(A: Sequence[float], k: float) -> Mat3:
    return (A[0] * k, A[1] * k, A[2] * k, A[3] * k, A[4] * k, A[5] * k, A[6] * k, A[7] * k,
            A[8] * k)


@njit
def add_diag(A: Sequence[float], k: float) -> Mat3:
    return (A[0] + k, A[1], A[2], A[3], A[4] + k, A[5], A[6], A[7], A[8] + k)


@njit
def dot(u: Sequence[float], v: Sequence[float]) -> float:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@njit
def norm(u: Sequence[float]) -> float:
    return (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]) ** 0.5


IDENTITY: Mat3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@njit
def solve_masked(A: Sequence[float], b: Sequence[float], m0: bool, m1: bool, m2: bool) -> Vec3:
    """Solve A_SS y_S = b_S on the index set S = {i : m_i}; y_i = 0 outside S.

    Rows and columns outside S are replaced by identity ones, so one 3×3 solve serves every S.
    """
    m = (m0, m1, m2)
    R = [0.0] * 9
    r = [0.0, 0.0, 0.0]
    for i in range(3):
        r[i] = b[i] if m[i] else 0.0
        for j in range(3):
            if m[i] and m[j]:
                R[3 * i + j] = A[3 * i + j]
            elif i == j:
                R[3 * i + j] = 1.0
    Rt = (R[0], R[1], R[2], R[3], R[4], R[5], R[6], R[7], R[8])
    return matvec(inv(Rt), (r[0], r[1], r[2]))
