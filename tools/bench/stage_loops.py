"""Compiled loops that run one stage of the compiled cycle ``n`` times on the same inputs, for
``tools.bench.reference.stages_us``: a stage timed this way pays no Python dispatch, as inside the
cycle. Module-level, so numba caches them like the cycle itself."""

from __future__ import annotations

from estimator._jit import njit
from estimator.dynamics import joint_terms
from estimator.force_approx import force_approx_kernel
from estimator.imm import _imm_kernel
from estimator.kinematics import fk


@njit
def fk_n(n, theta, x0, G):
    r = 0.0
    for _ in range(n):
        r += fk(theta, x0, 1e-11, 50, G)[1][0]
    return r


@njit
def terms_n(n, theta, qd, x, J, P, G):
    r = 0.0
    for _ in range(n):
        r += joint_terms(theta, qd, x, J, P, G)[2][0]
    return r


@njit
def imm_n(n, buf, age, meta, fpar, Q, flags, y, M, J, Jinv, Cqd, G, u, e, m_prev, dt):
    r = 0.0
    for _ in range(n):
        r += _imm_kernel(buf, age, meta, fpar, Q, flags, y, M, J, Jinv, Cqd, G, u, e, True, m_prev, dt)[2][0]
    return r


@njit
def control_n(n, qd, J, M, Cqd, G, tu, Fd, S, tmax, eps, acc):
    r = 0.0
    for _ in range(n):
        r += force_approx_kernel(qd, J, M, Cqd, G, tu, Fd, S, tmax, eps, acc, (False, False, False))[0]
    return r
