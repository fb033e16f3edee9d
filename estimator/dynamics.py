"""Lumped joint-space dynamics of the paper's Section 2.1.

    M(θ) θ̈ + C(θ, θ̇) θ̇ + G(θ) = τ_a + τ_in

    M = I_a I + m (J⁻¹)ᵀ J⁻¹
    C = c_d I + C_cor,  C_cor = m (J⁻¹)ᵀ d/dt(J⁻¹)      (d/dt(J⁻¹) by finite differences)
    G = G_arm(θ) − m (J⁻¹)ᵀ g                          (g the gravity vector, world frame)

with τ_in = J⁻ᵀ F for a force F on the handle, and F̂ = Jᵀ τ̂ back. G is +∂V/∂θ on the left-hand
side; with g = (0, 0, g) it is exactly the paper's −a g (m_a/2 + m_b) cos θ − m J⁻ᵀ [0, 0, g].
With I_a constant, Ṁ = C_cor + C_corᵀ, which the momentum observer relies on.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import mat3
from ._jit import njit
from .kinematics import OK, Kinematics, WorkspaceError, evaluate
from .params import DeviceParams

#: time step of the central difference for d/dt(J⁻¹) along the current motion [s]
DJINV_EPS = 1e-4


class JointTerms(NamedTuple):
    """Model terms at one state, floats (matrices flat row-major)."""

    theta_dot: mat3.Vec3
    J: mat3.Mat3
    Jinv: mat3.Mat3
    M: mat3.Mat3
    Cqd: mat3.Vec3  # C(θ, θ̇) θ̇, including c_d θ̇
    CcorT_qd: mat3.Vec3  # C_corᵀ θ̇ (momentum observer)
    G: mat3.Vec3
    theta: mat3.Vec3 | None = None  # the (measured) joint angles the terms were evaluated at


def model_tuple(p: DeviceParams) -> tuple:
    """Flat inertial parameters the kernels take: (I_a, m, c_d, a(m_a/2+m_b), gx, gy, gz)."""
    gx, gy, gz = p.gravity
    return (p.I_a, p.m, p.c_d, p.arm_gravity_moment, gx, gy, gz)


@njit
def gravity_arm(theta: tuple, P: tuple, G: tuple) -> tuple:
    """Arm part of G(θ): +∂V/∂θ of the thigh (mass centre at a/2) and knee (m_b) masses."""
    k, gx, gy, gz = P[3], P[4], P[5], P[6]
    if gx == 0.0 and gy == 0.0 and gz == 0.0:
        return (0.0, 0.0, 0.0)
    out = [0.0, 0.0, 0.0]
    for i in range(3):
        cf, sf = G[7 + 2 * i], G[8 + 2 * i]
        s1, c1 = math.sin(theta[i]), math.cos(theta[i])
        # ∂(arm point)/∂θ1 in world: R(φ)ᵀ (−sinθ1, 0, cosθ1)
        out[i] = -k * (gx * (-s1 * cf) + gy * (-s1 * sf) + gz * c1)
    return (out[0], out[1], out[2])


@njit
def joint_terms(theta: tuple, qd: tuple, x: tuple, J: tuple, P: tuple, G: tuple) -> tuple:
    """(status, J⁻¹, M, C θ̇, C_corᵀ θ̇, G) at (θ, θ̇) with x = FK(θ), J = J(x)."""
    Ia, m, cd = P[0], P[1], P[2]
    Jinv = mat3.inv(J)
    xdot = mat3.matvec(Jinv, qd)
    M = mat3.add_diag(mat3.scale(mat3.AtA(Jinv), m), Ia)
    # d/dt(J⁻¹): central difference of J⁻¹ along the current motion ẋ
    e = DJINV_EPS
    xp = (x[0] + e * xdot[0], x[1] + e * xdot[1], x[2] + e * xdot[2])
    xm = (x[0] - e * xdot[0], x[1] - e * xdot[1], x[2] - e * xdot[2])
    z3 = (0.0, 0.0, 0.0)
    s1, _, _, Jp, _ = evaluate(xp, z3, False, G)
    s2, _, _, Jm, _ = evaluate(xm, z3, False, G)
    Ap = mat3.inv(Jp)
    Am = mat3.inv(Jm)
    k = 0.5 / e
    dJi = (
        (Ap[0] - Am[0]) * k, (Ap[1] - Am[1]) * k, (Ap[2] - Am[2]) * k,
        (Ap[3] - Am[3]) * k, (Ap[4] - Am[4]) * k, (Ap[5] - Am[5]) * k,
        (Ap[6] - Am[6]) * k, (Ap[7] - Am[7]) * k, (Ap[8] - Am[8]) * k,
    )
    # C_cor θ̇ = m J⁻ᵀ (dJ⁻¹) θ̇ ;  C_corᵀ θ̇ = m (dJ⁻¹)ᵀ J⁻¹ θ̇ = m (dJ⁻¹)ᵀ ẋ
    a = mat3.matTvec(Jinv, mat3.matvec(dJi, qd))
    b = mat3.matTvec(dJi, xdot)
    Cqd = (cd * qd[0] + m * a[0], cd * qd[1] + m * a[1], cd * qd[2] + m * a[2])
    CcorT = (m * b[0], m * b[1], m * b[2])
    ga = gravity_arm(theta, P, G)
    gp = mat3.matTvec(Jinv, (P[4], P[5], P[6]))
    Gv = (ga[0] - m * gp[0], ga[1] - m * gp[1], ga[2] - m * gp[2])
    st = s1 if s1 != OK else s2
    return st, Jinv, M, Cqd, CcorT, Gv, dJi


class Dynamics:
    """The host's model of the device (also the plant's mechanism)."""

    def __init__(self, params: DeviceParams, kin: Kinematics | None = None) -> None:
        self.p = params
        self.kin = kin or Kinematics(params)
        self.P = model_tuple(params)

    def terms(self, theta: mat3.Vec3, theta_dot: mat3.Vec3, x: mat3.Vec3, J: mat3.Mat3
              ) -> JointTerms:
        """All model terms at (θ, θ̇), given the pose x = FK(θ) and J(x)."""
        st, Jinv, M, Cqd, CcorT, Gv, _ = joint_terms(theta, theta_dot, x, J, self.P, self.kin.G)
        if st != OK:
            raise WorkspaceError(f"d/dt(J⁻¹) stencil around x = {x} m leaves the workspace")
        return JointTerms(theta_dot, J, Jinv, M, Cqd, CcorT, Gv, tuple(theta))

    def gravity_arm(self, theta: mat3.Vec3) -> mat3.Vec3:
        return gravity_arm(theta, self.P, self.kin.G)

    # ---------------------------------------------------------------- public (numpy)
    def _at(self, x, theta_dot=(0.0, 0.0, 0.0)):
        xt = tuple(map(float, x))
        theta, J, _ = self.kin.evaluate(xt)
        return joint_terms(theta, tuple(map(float, theta_dot)), xt, J, self.P, self.kin.G)

    def mass_matrix(self, x) -> np.ndarray:
        """M(θ(x)) [kg·m²]."""
        return np.array(self._at(x)[2]).reshape(3, 3)

    def coriolis_matrix(self, x, theta_dot) -> np.ndarray:
        """C_cor(θ, θ̇) = m J⁻ᵀ d/dt(J⁻¹) (without the c_d I term) [kg·m²/s]."""
        r = self._at(x, theta_dot)
        Jinv = np.array(r[1]).reshape(3, 3)
        return self.p.m * Jinv.T @ np.array(r[6]).reshape(3, 3)

    def gravity_vector(self, x) -> np.ndarray:
        """G(θ(x)) [N·m]."""
        return np.array(self._at(x)[5])

    def force_to_torque(self, x, F) -> np.ndarray:
        """τ_in = J⁻ᵀ F."""
        Jinv = np.linalg.inv(self.kin.jacobian(x))
        return Jinv.T @ np.asarray(F, dtype=float)

    def torque_to_force(self, x, tau) -> np.ndarray:
        """F = Jᵀ τ."""
        return self.kin.jacobian(x).T @ np.asarray(tau, dtype=float)
