"""The device's rigid-body motion: the truth the estimator is compared against.

The same lumped model as ``estimator.dynamics``, integrated in task space where the inverse
kinematics is closed form (no Newton FK per sub-step):

    (m I + I_a JᵀJ) ẍ = F_user + m g + Jᵀ (τ_brake − c_d θ̇ − G_arm(θ) − I_a J̇ ẋ),   θ̇ = J ẋ

Premultiplying by J⁻ᵀ gives back M θ̈ + C θ̇ + G = τ_a + J⁻ᵀ F_user exactly. Classic RK4; the
user force (profile + hand impedance) is re-evaluated at every stage, so the impedance is
integrated, not held; the brake torque is held over the step (zero-order hold, as the brake node
applies it). The RK4 step is a numba kernel; the profile is sampled in Python at the stage times.

Brakes with stick–slip (``Plant.step_brakes``): each brake gives a torque *magnitude* u_i ≥ 0. A
sliding joint gets −sign(θ̇_i)·u_i; a still joint is held by whatever torque |λ_i| ≤ u_i keeps it still
(the constraint θ̈_i = 0 solved exactly with the other joints' dynamics); it breaks away only when
the holding torque would exceed u_i. Modes are held over an RK4 step; a sliding joint that would
reverse within a step is instead stopped at the step's start (M-orthogonal velocity projection,
which only removes energy) and the step redone, or — if its brake cannot hold it — passed through
zero with no brake torque for that step. So the brakes only ever dissipate (τ_i θ̇_i ≤ 0).

Any pose outside the workspace or near a singularity raises ``WorkspaceError``: nothing is clamped.
"""

from __future__ import annotations

from dataclasses import dataclass

from estimator import mat3
from estimator._jit import njit
from estimator.dynamics import gravity_arm, model_tuple
from estimator.kinematics import OK, Kinematics, WorkspaceError, evaluate, singularity
from estimator.mat3 import ZERO3
from estimator.params import DeviceParams

from .operator import Operator

#: the profile at a step's end is taken as its left limit, so a force jump that lies on the step
#: grid (square-wave edges on the 1 kHz samples) falls between two steps, not inside one [s]
LEFT_LIMIT = 1e-7


@dataclass
class PlantState:
    t: float
    x: mat3.Vec3
    xdot: mat3.Vec3


@njit
def _hand(f: tuple, x: tuple, v: tuple, K: float, B: float, rest: tuple) -> tuple:
    return (
        f[0] - K * (x[0] - rest[0]) - B * v[0],
        f[1] - K * (x[1] - rest[1]) - B * v[1],
        f[2] - K * (x[2] - rest[2]) - B * v[2],
    )


# brake modes per joint
SLIDE_POS, SLIDE_NEG, STUCK, FREE = 1, -1, 0, 2


@njit
def accel_modes(x: tuple, v: tuple, F: tuple, u: tuple, modes: tuple, tau_fixed: tuple, P: tuple,
                G: tuple) -> tuple:
    """(status, ẍ, τ_brake) of the task-space model: sliding joints get ∓u_i, stuck joints are held
    (θ̈_i = 0), and ``tau_fixed`` is a joint torque applied as given (``Plant.step``)."""
    Ia, m, cd = P[0], P[1], P[2]
    st, _, theta, J, h = evaluate(x, v, True, G)
    z3 = (0.0, 0.0, 0.0)
    if st != OK:
        return st, z3, z3
    qd = mat3.matvec(J, v)
    ga = gravity_arm(theta, P, G)
    tsl = [tau_fixed[0], tau_fixed[1], tau_fixed[2]]
    for i in range(3):
        if modes[i] == SLIDE_POS:
            tsl[i] -= u[i]
        elif modes[i] == SLIDE_NEG:
            tsl[i] += u[i]
    jt = (
        tsl[0] - cd * qd[0] - ga[0] - Ia * h[0],
        tsl[1] - cd * qd[1] - ga[1] - Ia * h[1],
        tsl[2] - cd * qd[2] - ga[2] - Ia * h[2],
    )
    f = mat3.matTvec(J, jt)
    rhs = (F[0] + m * P[4] + f[0], F[1] + m * P[5] + f[1], F[2] + m * P[6] + f[2])
    Linv = mat3.inv(mat3.add_diag(mat3.scale(mat3.AtA(J), Ia), m))
    a = mat3.matvec(Linv, rhs)
    s0, s1, s2 = modes[0] == STUCK, modes[1] == STUCK, modes[2] == STUCK
    lam = z3
    if s0 or s1 or s2:
        # θ̈ = J ẍ + h and M⁻¹ = J Λ⁻¹ Jᵀ: hold θ̈_S = 0 with joint torques λ_S
        qdd0 = mat3.matvec(J, a)
        qdd0 = (qdd0[0] + h[0], qdd0[1] + h[1], qdd0[2] + h[2])
        Minv = mat3.matmul(mat3.matmul(J, Linv), mat3.transpose(J))
        lam = mat3.solve_masked(Minv, (-qdd0[0], -qdd0[1], -qdd0[2]), s0, s1, s2)
        da = mat3.matvec(Linv, mat3.matTvec(J, lam))
        a = (a[0] + da[0], a[1] + da[1], a[2] + da[2])
    tau = (tsl[0] + lam[0], tsl[1] + lam[1], tsl[2] + lam[2])
    return OK, a, tau


@njit
def rk4_modes(x: tuple, v: tuple, h: float, f1: tuple, f2: tuple, f4: tuple, K: float, B: float,
              rest: tuple, u: tuple, modes: tuple, tau_fixed: tuple, P: tuple, G: tuple) -> tuple:
    """(status, x, ẋ, τ_brake at the step start) after one RK4 step with the brake modes held."""
    s1, a1, tau = accel_modes(x, v, _hand(f1, x, v, K, B, rest), u, modes, tau_fixed, P, G)
    x2 = (x[0] + 0.5 * h * v[0], x[1] + 0.5 * h * v[1], x[2] + 0.5 * h * v[2])
    v2 = (v[0] + 0.5 * h * a1[0], v[1] + 0.5 * h * a1[1], v[2] + 0.5 * h * a1[2])
    s2, a2, _ = accel_modes(x2, v2, _hand(f2, x2, v2, K, B, rest), u, modes, tau_fixed, P, G)
    x3 = (x[0] + 0.5 * h * v2[0], x[1] + 0.5 * h * v2[1], x[2] + 0.5 * h * v2[2])
    v3 = (v[0] + 0.5 * h * a2[0], v[1] + 0.5 * h * a2[1], v[2] + 0.5 * h * a2[2])
    s3, a3, _ = accel_modes(x3, v3, _hand(f2, x3, v3, K, B, rest), u, modes, tau_fixed, P, G)
    x4 = (x[0] + h * v3[0], x[1] + h * v3[1], x[2] + h * v3[2])
    v4 = (v[0] + h * a3[0], v[1] + h * a3[1], v[2] + h * a3[2])
    s4, a4, _ = accel_modes(x4, v4, _hand(f4, x4, v4, K, B, rest), u, modes, tau_fixed, P, G)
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
    return max(s1, s2, s3, s4), xn, vn, tau


@njit
def project_stuck(x: tuple, v: tuple, stuck: tuple, P: tuple, G: tuple) -> tuple:
    """Remove the stuck joints' rates, M-orthogonally (a plastic stop: energy only decreases)."""
    Ia, m = P[0], P[1]
    st, _, _, J, _ = evaluate(x, (0.0, 0.0, 0.0), False, G)
    if st != OK or not (stuck[0] or stuck[1] or stuck[2]):
        return v
    qd = mat3.matvec(J, v)
    Linv = mat3.inv(mat3.add_diag(mat3.scale(mat3.AtA(J), Ia), m))
    Minv = mat3.matmul(mat3.matmul(J, Linv), mat3.transpose(J))
    # θ̇⁺ = θ̇ − M⁻¹E (EᵀM⁻¹E)⁻¹ Eᵀθ̇ ; in task space ẋ⁺ = ẋ − Λ⁻¹Jᵀ y
    y = mat3.solve_masked(Minv, qd, stuck[0], stuck[1], stuck[2])
    dv = mat3.matvec(Linv, mat3.matTvec(J, y))
    return (v[0] - dv[0], v[1] - dv[1], v[2] - dv[2])


@njit
def release(x: tuple, v: tuple, u: tuple, F: tuple, modes: tuple, reversing: bool, P: tuple,
            G: tuple) -> tuple:
    """Break stuck joints away, one at a time, while their holding torque exceeds u_i.

    A joint stopped mid-step (``reversing``) whose brake cannot hold it passes through zero
    with no brake torque for this step (FREE), so its brake never pushes it along.
    """
    m = [modes[0], modes[1], modes[2]]
    z3 = (0.0, 0.0, 0.0)
    for _ in range(3):
        _, _, tau = accel_modes(x, v, F, u, (m[0], m[1], m[2]), z3, P, G)
        worst, over = -1, 0.0
        for i in range(3):
            if m[i] == STUCK and abs(tau[i]) - u[i] > over:
                worst, over = i, abs(tau[i]) - u[i]
        if worst < 0:
            break
        if reversing:
            m[worst] = FREE
        else:
            # held by +λ against a negative push: it moves negative, the brake opposes (+u)
            m[worst] = SLIDE_NEG if tau[worst] > 0.0 else SLIDE_POS
    return (m[0], m[1], m[2])


@njit
def brake_substep(x: tuple, v: tuple, h: float, f1: tuple, f2: tuple, f4: tuple, K: float, B: float,
                  rest: tuple, u: tuple, prev: tuple, P: tuple, G: tuple) -> tuple:
    """(status, x, ẋ, modes, τ_brake): one RK4 step with stick–slip (module docstring)."""
    z3 = (0.0, 0.0, 0.0)
    st, _, _, J, _ = evaluate(x, z3, False, G)
    if st != OK:
        return st, x, v, prev, z3
    qd = mat3.matvec(J, v)
    m = [0, 0, 0]
    for i in range(3):
        if u[i] <= 0.0:
            m[i] = FREE
        elif prev[i] == STUCK or qd[i] == 0.0:
            m[i] = STUCK
        else:
            m[i] = SLIDE_POS if qd[i] > 0.0 else SLIDE_NEG
    F1 = _hand(f1, x, v, K, B, rest)
    modes = release(x, v, u, F1, (m[0], m[1], m[2]), False, P, G)
    st, xn, vn, tau = rk4_modes(x, v, h, f1, f2, f4, K, B, rest, u, modes, z3, P, G)
    if st == OK:
        st2, _, _, Jn, _ = evaluate(xn, z3, False, G)
        if st2 == OK:
            qn = mat3.matvec(Jn, vn)
            r = [modes[0], modes[1], modes[2]]
            changed = False
            for i in range(3):
                if (modes[i] == SLIDE_POS or modes[i] == SLIDE_NEG) and qn[i] * modes[i] < 0.0:
                    r[i] = STUCK  # would reverse: it stopped inside this step
                    changed = True
            if changed:
                v = project_stuck(x, v, (r[0] == STUCK, r[1] == STUCK, r[2] == STUCK), P, G)
                modes = release(x, v, u, F1, (r[0], r[1], r[2]), True, P, G)
                st, xn, vn, tau = rk4_modes(x, v, h, f1, f2, f4, K, B, rest, u, modes, z3, P, G)
    if st != OK:
        return st, x, v, modes, tau
    vn = project_stuck(xn, vn, (modes[0] == STUCK, modes[1] == STUCK, modes[2] == STUCK), P, G)
    return OK, xn, vn, modes, tau


_ALL_FREE = (FREE, FREE, FREE)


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
        self.modes: tuple[int, int, int] | None = None  # brake modes, set by step_brakes
        self.brake_torque: mat3.Vec3 = ZERO3  # joint torque the brakes applied last step [N·m]

    def step(self, dt: float, operator: Operator, tau_b: mat3.Vec3 = ZERO3) -> PlantState:
        """Advance by ``dt`` under the operator's hand force and the brake torque τ_b."""
        h = dt / self.substeps
        t, x, v = self.state.t, self.state.x, self.state.xdot
        prof, K, B, rest = operator.profile, operator.K, operator.B, operator.rest
        for _ in range(self.substeps):
            f1 = prof(t)
            f2 = prof(t + 0.5 * h)
            f4 = prof(t + h - LEFT_LIMIT)
            st, x, v, _ = rk4_modes(x, v, h, f1, f2, f4, K, B, rest, ZERO3, _ALL_FREE, tau_b,
                                    self.P, self.kin.G)
            if st != OK:
                raise WorkspaceError(f"plant left the workspace during t = {t:.4f} s (x = {x} m)")
            t += h
        self._pose = self._check(x, t)
        self.state = PlantState(t, x, v)
        return self.state

    def step_brakes(self, dt: float, operator: Operator, u: mat3.Vec3) -> PlantState:
        """Advance by ``dt`` with brake torque magnitudes u_i ≥ 0 [N·m] and stick–slip."""
        if min(u) < 0.0:
            raise ValueError(f"brake torque magnitudes must be ≥ 0 N·m, got {u}")
        u = (float(u[0]), float(u[1]), float(u[2]))
        h = dt / self.substeps
        P, G = self.P, self.kin.G
        prof, K, B, rest = operator.profile, operator.K, operator.B, operator.rest
        t, x, v = self.state.t, self.state.x, self.state.xdot
        modes = self.modes or (FREE, FREE, FREE)
        for _ in range(self.substeps):
            st, x, v, modes, tau = brake_substep(x, v, h, prof(t), prof(t + 0.5 * h),
                                                 prof(t + h - LEFT_LIMIT), K, B, rest, u, modes, P, G)
            if st != OK:
                raise WorkspaceError(f"plant left the workspace during t = {t:.4f} s (x = {x} m)")
            self.modes = modes
            self.brake_torque = tau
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
