"""The device's rigid-body motion: the truth the estimator is compared against.

The same lumped model as ``estimator.dynamics``, integrated in task space where the inverse
kinematics is closed form (no Newton FK per sub-step):

    (m I + I_a JᵀJ) ẍ = F_user + m g + Jᵀ (τ_brake − c_d θ̇ − G_arm(θ) − I_a J̇ ẋ),   θ̇ = J ẋ

Premultiplying by J⁻ᵀ gives back M θ̈ + C θ̇ + G = τ_a + J⁻ᵀ F_user exactly. Classic RK4; the
user force (profile + hand impedance) is re-evaluated at every stage, so the impedance is
integrated, not held; the brake torque is held over the step (zero-order hold, as the brake node
applies it). The RK4 step is a numba kernel; the profile is sampled in Python at the stage times.

Any pose outside the workspace or near a singularity raises ``WorkspaceError``: nothing is clamped.
"""

from __future__ import annotations

from dataclasses import dataclass

from estimator import mat3
from estimator._jit import njit
from estimator.dynamics import gravity_arm, model_tuple
from estimator.kinematics import OK, Kinematics, WorkspaceError, evaluate, singularity
from estimator.params import DeviceParams

from .operator import Operator

ZERO3: mat3.Vec3 = (0.0, 0.0, 0.0)
#: the profile at a step's end is taken as its left limit, so a force jump that lies on the step
#: grid (square-wave edges on the 1 kHz samples) falls between two steps, not inside one [s]
LEFT_LIMIT = 1e-7


@dataclass
class PlantState:
    t: float
    x: mat3.Vec3
    xdot: mat3.Vec3


@njit
def accel(x: tuple, v: tuple, F: tuple, tau_b: tuple, P: tuple, G: tuple) -> tuple:
    """(status, ẍ) of the task-space model."""
    Ia, m, cd = P[0], P[1], P[2]
    st, _, theta, J, h = evaluate(x, v, True, G)
    if st != OK:
        return st, (0.0, 0.0, 0.0)
    qd = mat3.matvec(J, v)
    ga = gravity_arm(theta, P, G)
    jt = (
        tau_b[0] - cd * qd[0] - ga[0] - Ia * h[0],
        tau_b[1] - cd * qd[1] - ga[1] - Ia * h[1],
        tau_b[2] - cd * qd[2] - ga[2] - Ia * h[2],
    )
    f = mat3.matTvec(J, jt)
    rhs = (F[0] + m * P[4] + f[0], F[1] + m * P[5] + f[1], F[2] + m * P[6] + f[2])
    Lam = mat3.add_diag(mat3.scale(mat3.AtA(J), Ia), m)
    return OK, mat3.matvec(mat3.inv(Lam), rhs)


@njit
def _hand(f: tuple, x: tuple, v: tuple, K: float, B: float, rest: tuple) -> tuple:
    return (
        f[0] - K * (x[0] - rest[0]) - B * v[0],
        f[1] - K * (x[1] - rest[1]) - B * v[1],
        f[2] - K * (x[2] - rest[2]) - B * v[2],
    )


@njit
def rk4_step(x: tuple, v: tuple, h: float, f1: tuple, f2: tuple, f4: tuple, K: float, B: float,
             rest: tuple, tau_b: tuple, P: tuple, G: tuple) -> tuple:
    """(status, x, ẋ) after one RK4 step; f1/f2/f4 the hand profile at t, t+h/2, t+h."""
    s1, a1 = accel(x, v, _hand(f1, x, v, K, B, rest), tau_b, P, G)
    x2 = (x[0] + 0.5 * h * v[0], x[1] + 0.5 * h * v[1], x[2] + 0.5 * h * v[2])
    v2 = (v[0] + 0.5 * h * a1[0], v[1] + 0.5 * h * a1[1], v[2] + 0.5 * h * a1[2])
    s2, a2 = accel(x2, v2, _hand(f2, x2, v2, K, B, rest), tau_b, P, G)
    x3 = (x[0] + 0.5 * h * v2[0], x[1] + 0.5 * h * v2[1], x[2] + 0.5 * h * v2[2])
    v3 = (v[0] + 0.5 * h * a2[0], v[1] + 0.5 * h * a2[1], v[2] + 0.5 * h * a2[2])
    s3, a3 = accel(x3, v3, _hand(f2, x3, v3, K, B, rest), tau_b, P, G)
    x4 = (x[0] + h * v3[0], x[1] + h * v3[1], x[2] + h * v3[2])
    v4 = (v[0] + h * a3[0], v[1] + h * a3[1], v[2] + h * a3[2])
    s4, a4 = accel(x4, v4, _hand(f4, x4, v4, K, B, rest), tau_b, P, G)
    st = max(s1, s2, s3, s4)
    k = h / 6.0
    xn = (
        x[0] + k * (v[0] + 2.0 * v2[0] + 2.0 * v3[0] + v4[0]),
        x[1] + k * (v[1] + 2.0 * v2[1] + 2.0 * v3[1] + v4[1]),
        x[2] + k * (v[2] + 2.0 * v2[2] + 2.0 * v3[2] + v4[2]),
    )
    vn = (
        v[0] + k * (a1[0] + 2.0 * a2[0] + 2.0 * a3[0] + a4[0]),
        v[1] + k * (a1[1] + 2.0 * a2[1] + 2.0 * a3[1] + a4[1]),
        v[2] + k * (a1[2] + 2.0 * a2[2] + 2.0 * a3[2] + a4[2]),
    )
    return st, xn, vn


class Plant:
    """Task-space RK4 integrator of the Delta; ``substeps`` RK4 steps per call to ``step``."""

    def __init__(self, params: DeviceParams, x0: mat3.Vec3, xdot0: mat3.Vec3 = ZERO3,
                 substeps: int = 1, t0: float = 0.0) -> None:
        self.p = params
        self.kin = Kinematics(params)
        self.P = model_tuple(params)
        self.substeps = int(substeps)
        self.state = PlantState(t0, tuple(map(float, x0)), tuple(map(float, xdot0)))
        self._pose = self._check(self.state.x, t0)

    def step(self, dt: float, operator: Operator, tau_b: mat3.Vec3 = ZERO3) -> PlantState:
        """Advance by ``dt`` under the operator's hand force and the brake torque τ_b."""
        h = dt / self.substeps
        t, x, v = self.state.t, self.state.x, self.state.xdot
        prof, K, B, rest = operator.profile, operator.K, operator.B, operator.rest
        for _ in range(self.substeps):
            f1 = prof(t)
            f2 = prof(t + 0.5 * h)
            f4 = prof(t + h - LEFT_LIMIT)
            st, x, v = rk4_step(x, v, h, f1, f2, f4, K, B, rest, tau_b, self.P, self.kin.G)
            if st != OK:
                raise WorkspaceError(f"plant left the workspace during t = {t:.4f} s (x = {x} m)")
            t += h
        self._pose = self._check(x, t)
        self.state = PlantState(t, x, v)
        return self.state

    # ------------------------------------------------------------------ readouts
    def joint_state(self) -> tuple[mat3.Vec3, mat3.Vec3]:
        """True (θ, θ̇) of the actuated joints."""
        theta, J = self._pose
        return theta, mat3.matvec(J, self.state.xdot)

    @property
    def jacobian(self) -> mat3.Mat3:
        """J at the current pose (flat row-major)."""
        return self._pose[1]

    def kinetic_energy(self) -> float:
        """½ ẋᵀ (m I + I_a JᵀJ) ẋ = ½ θ̇ᵀ M θ̇ [J]."""
        qd = mat3.matvec(self._pose[1], self.state.xdot)
        v = self.state.xdot
        return 0.5 * (self.p.m * mat3.dot(v, v) + self.p.I_a * mat3.dot(qd, qd))

    def _check(self, x: mat3.Vec3, t: float) -> tuple[mat3.Vec3, mat3.Mat3]:
        """θ and J at x; raises WorkspaceError outside the workspace or near a singularity."""
        try:
            theta, J, _ = self.kin.evaluate(x)
        except WorkspaceError as err:
            raise WorkspaceError(f"plant left the workspace at t = {t:.4f} s: {err}") from err
        mu = singularity(J, mat3.inv(J))
        if not mu >= Kinematics.SINGULARITY_LIMIT:
            raise WorkspaceError(
                f"plant is near a singularity at t = {t:.4f} s, x = {x} m "
                f"(measure {mu:.3f} < {Kinematics.SINGULARITY_LIMIT})")
        return theta, J
