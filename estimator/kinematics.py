"""Falcon-style modified-Delta kinematics (Stamper / libnifalcon convention).

Per leg i, with p = R(φ_i) x − (r, s, 0) in the leg frame (u, v, w), the loop closure is

    p_u = a cosθ1 + (d + e + b sinθ3) cosθ2 − c
    p_v = b cosθ3 − f
    p_w = a sinθ1 + (d + e + b sinθ3) sinθ2

θ1 is the actuated (braked) joint, θ2 the knee, θ3 the shin angle. Inverse kinematics is closed
form; forward kinematics is a damped Newton iteration on it. The Jacobian follows the paper's
convention θ̇ = J ẋ: projecting the loop velocity on the shin direction ŝ removes the passive joint
rates, so row_i(J) = ŝ_iᵀ R(φ_i) / (a sinθ3 sin(θ2 − θ1)). Its time derivative J̇ is closed form too.

The hot-path kernels are numba-compiled functions of plain floats and a geometry tuple (see
``mat3``); they report failure by a status code, and the ``Kinematics`` wrapper turns that into a
``WorkspaceError`` with the details. The public methods return numpy.
"""

from __future__ import annotations

import math

import numpy as np

from . import mat3
from ._jit import njit
from .mat3 import ZERO3
from .params import HOME, DeviceParams


class WorkspaceError(ValueError):
    """A pose is outside the reachable workspace or too close to a singularity."""


# status codes of the kernels
OK, SHIN_UNREACHABLE, THIGH_UNREACHABLE, FK_NO_CONVERGENCE = 0, 1, 2, 3


def geometry(p: DeviceParams) -> tuple:
    """Flat geometry tuple the kernels take: (a, b, c, d+e, f, r, s, cosφ1, sinφ1, …)."""
    legs = []
    for phi in p.leg_angles:
        legs += [math.cos(phi), math.sin(phi)]
    return (p.a, p.b, p.c, p.d + p.e, p.f, p.r, p.s, *legs)


@njit
def leg_angles(x: float, y: float, z: float, i: int, G: tuple) -> tuple:
    """(status, θ1, θ2, θ3) of leg i by the closed-form IK."""
    a, b, c, K0, f, r, s = G[0], G[1], G[2], G[3], G[4], G[5], G[6]
    cf, sf = G[7 + 2 * i], G[8 + 2 * i]
    pu = cf * x + sf * y - r
    pv = -sf * x + cf * y - s
    pw = z
    cos3 = (pv + f) / b
    if not (-1.0 < cos3 < 1.0):
        return SHIN_UNREACHABLE, cos3, 0.0, 0.0
    th3 = math.acos(cos3)
    K = K0 + b * math.sin(th3)
    q = pu + c
    base = pw * pw + q * q + a * a - K * K
    l0 = base - 2.0 * a * q
    l1 = -4.0 * a * pw
    l2 = base + 2.0 * a * q
    disc = l1 * l1 - 4.0 * l0 * l2
    if disc < 0.0 or l2 == 0.0:
        return THIGH_UNREACHABLE, disc, 0.0, 0.0
    th1 = 2.0 * math.atan((-l1 - math.sqrt(disc)) / (2.0 * l2))
    th2 = math.atan2(pw - a * math.sin(th1), q - a * math.cos(th1))
    return OK, th1, th2, th3


@njit
def evaluate(x: tuple, xdot: tuple, want_h: bool, G: tuple) -> tuple:
    """(status, leg, θ, J, h): θ(x), J(x) flat row-major, h = J̇ ẋ if ``want_h``."""
    a, b, K0 = G[0], G[1], G[3]
    th = [0.0, 0.0, 0.0]
    J = [0.0] * 9
    h = [0.0, 0.0, 0.0]
    for i in range(3):
        st, th1, th2, th3 = leg_angles(x[0], x[1], x[2], i, G)
        if st != OK:
            z3 = (0.0, 0.0, 0.0)
            return st, i, z3, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), z3
        cf, sf = G[7 + 2 * i], G[8 + 2 * i]
        s1, c1 = math.sin(th1), math.cos(th1)
        s2, c2 = math.sin(th2), math.cos(th2)
        s3, c3 = math.sin(th3), math.cos(th3)
        s21 = s2 * c1 - c2 * s1  # sin(θ2 − θ1)
        D = a * s3 * s21
        # ŝ in the leg frame, rotated to world: row_i(J) = ŝᵀ R(φ) / D
        su, sv, sw = s3 * c2, c3, s3 * s2
        th[i] = th1
        J[3 * i] = (su * cf - sv * sf) / D
        J[3 * i + 1] = (su * sf + sv * cf) / D
        J[3 * i + 2] = sw / D
        if want_h:
            # leg-frame velocity ṗ = R ẋ, then all three leg joint rates
            pud = cf * xdot[0] + sf * xdot[1]
            pvd = -sf * xdot[0] + cf * xdot[1]
            pwd = xdot[2]
            K = K0 + b * s3
            th1d = (su * pud + sv * pvd + sw * pwd) / D
            th3d = -pvd / (b * s3)
            c21 = c2 * c1 + s2 * s1  # cos(θ2 − θ1)
            th2d = (-s2 * pud + c2 * pwd - a * c21 * th1d) / K
            # ŝ̇ = ∂ŝ/∂θ2 θ̇2 + ∂ŝ/∂θ3 θ̇3
            sud = -s3 * s2 * th2d + c3 * c2 * th3d
            svd = -s3 * th3d
            swd = s3 * c2 * th2d + c3 * s2 * th3d
            Dd = a * (c3 * th3d * s21 + s3 * c21 * (th2d - th1d))
            # h_i = J̇_row · ẋ = (ṅ·ẋ)/D − (n·ẋ) Ḋ/D²,  with n·ẋ/D = θ̇1
            ndx = (sud * cf - svd * sf) * xdot[0] + (sud * sf + svd * cf) * xdot[1] + swd * pwd
            h[i] = (ndx - th1d * Dd) / D
    Jt = (J[0], J[1], J[2], J[3], J[4], J[5], J[6], J[7], J[8])
    return OK, -1, (th[0], th[1], th[2]), Jt, (h[0], h[1], h[2])


@njit
def fk(theta: tuple, x0: tuple, tol: float, max_iter: int, G: tuple) -> tuple:
    """(status, x, J, residual): damped Newton on θ(x) = θ_meas from x0."""
    z3 = (0.0, 0.0, 0.0)
    st, leg, th, J, _ = evaluate(x0, z3, False, G)
    if st != OK:
        return st, x0, J, math.inf
    x = x0
    res = (theta[0] - th[0], theta[1] - th[1], theta[2] - th[2])
    err = max(abs(res[0]), abs(res[1]), abs(res[2]))
    for _ in range(max_iter):
        if err < tol:
            return OK, x, J, err
        dx = mat3.matvec(mat3.inv(J), res)
        lam = 1.0
        while True:
            xn = (x[0] + lam * dx[0], x[1] + lam * dx[1], x[2] + lam * dx[2])
            stn, _, thn, Jn, _ = evaluate(xn, z3, False, G)
            if stn == OK:
                resn = (theta[0] - thn[0], theta[1] - thn[1], theta[2] - thn[2])
                errn = max(abs(resn[0]), abs(resn[1]), abs(resn[2]))
                if errn < err or errn < tol:
                    break
            lam *= 0.5
            if lam < 1e-6:
                if err < 1e-9:  # already at floating-point resolution
                    return OK, x, J, err
                return FK_NO_CONVERGENCE, x, J, err
        x, J, res, err = xn, Jn, resn, errn
    if err < 1e-9:
        return OK, x, J, err
    return FK_NO_CONVERGENCE, x, J, err


@njit
def singularity(J: tuple, Jinv: tuple) -> float:
    """3 / (‖J‖_F ‖J⁻¹‖_F) ∈ (0, 1]: 1 is isotropic, 0 singular (cheap 1/cond(J) proxy)."""
    nJ = 0.0
    nJi = 0.0
    for k in range(9):
        nJ += J[k] * J[k]
        nJi += Jinv[k] * Jinv[k]
    return 3.0 / math.sqrt(nJ * nJi)




class Kinematics:
    """Kinematics of one device. Immutable; safe to share between threads."""

    #: below this singularity measure a pose is treated as unusable (cond(J) ≳ 30)
    SINGULARITY_LIMIT = 0.05

    def __init__(self, params: DeviceParams) -> None:
        self.p = params
        self.G = geometry(params)

    # ---------------------------------------------------------------- floats
    @staticmethod
    def _raise(st: int, leg: int, x) -> None:
        what = {SHIN_UNREACHABLE: "the shin cannot reach", THIGH_UNREACHABLE:
                "the thigh cannot reach the knee"}.get(st, f"status {st}")
        raise WorkspaceError(f"pose {tuple(x)} m is outside the workspace: leg {leg + 1}: {what}")

    def theta(self, x: float, y: float, z: float) -> mat3.Vec3:
        """Actuated joint angles θ(x) (closed-form IK), floats."""
        st, leg, th, _, _ = evaluate((x, y, z), ZERO3, False, self.G)
        if st != OK:
            self._raise(st, leg, (x, y, z))
        return th

    def evaluate(self, x: mat3.Vec3, xdot: mat3.Vec3 | None = None):
        """θ(x), J(x) (flat row-major) and, if ``xdot`` is given, h = J̇ ẋ (else None)."""
        st, leg, th, J, h = evaluate(x, ZERO3 if xdot is None else xdot, xdot is not None, self.G)
        if st != OK:
            self._raise(st, leg, x)
        return th, J, (h if xdot is not None else None)

    def jacobian_flat(self, x: mat3.Vec3) -> mat3.Mat3:
        return self.evaluate(x)[1]

    def fk_flat(self, theta: mat3.Vec3, x0: mat3.Vec3 = HOME, tol: float = 1e-11,
                max_iter: int = 50) -> tuple[mat3.Vec3, mat3.Mat3]:
        """Forward kinematics by damped Newton on θ(x) = θ_meas, returns (x, J(x)).

        Steps are halved while they leave the workspace or increase the residual, so the
        iteration converges from the workspace centre to any reachable pose.
        """
        st, x, J, err = fk(tuple(theta), tuple(x0), tol, max_iter, self.G)
        if st == OK:
            return x, J
        if st == FK_NO_CONVERGENCE:
            raise WorkspaceError(
                f"FK did not converge for θ = {np.degrees(theta).round(3)} deg "
                f"(residual {err:.3g} rad): pose unreachable")
        raise WorkspaceError(f"FK start point {tuple(x0)} m is outside the workspace")

    def singularity_flat(self, J: mat3.Mat3, Jinv: mat3.Mat3) -> float:
        return singularity(J, Jinv)

    # ---------------------------------------------------------------- public (numpy)
    def ik(self, x) -> np.ndarray:
        """Actuated joint angles θ [rad] for the end-effector position x [m]."""
        x = np.asarray(x, dtype=float)
        return np.array(self.theta(float(x[0]), float(x[1]), float(x[2])))

    def fk(self, theta, x0=HOME) -> np.ndarray:
        """End-effector position x [m] for joint angles θ [rad]; raises WorkspaceError."""
        t = tuple(map(float, np.asarray(theta, dtype=float)))
        return np.array(self.fk_flat(t, tuple(map(float, x0)))[0])

    def jacobian(self, x) -> np.ndarray:
        """J(x) with θ̇ = J ẋ [rad/m]."""
        return np.array(self.jacobian_flat(tuple(map(float, x)))).reshape(3, 3)

    def jdot_xdot(self, x, xdot) -> np.ndarray:
        """h = J̇(x, ẋ) ẋ [rad/s²]."""
        return np.array(self.evaluate(tuple(map(float, x)), tuple(map(float, xdot)))[2])

    def singularity_measure(self, x) -> float:
        """1 / cond₂(J(x)) ∈ (0, 1]: 1 is isotropic, → 0 at a singularity."""
        return 1.0 / float(np.linalg.cond(self.jacobian(x)))

    def check_pose(self, x) -> None:
        """Raise WorkspaceError if x is unreachable or too close to a singularity."""
        J = self.jacobian_flat(tuple(map(float, x)))
        mu = singularity(J, mat3.inv(J))
        if mu < self.SINGULARITY_LIMIT:
            raise WorkspaceError(f"pose {tuple(x)} m is near a singularity (measure {mu:.3f})")
