"""Force-approximation controller for a brake-actuated (passive) device.

A brake can only dissipate, so brake i's joint torque τ_i opposes the joint's motion and is
bounded by τ_max (docs/brakes.md). Per joint the admissible interval is

    θ̇_i >  ε : [−τ_max, 0]          θ̇_i < −ε : [0, τ_max]
    |θ̇_i| ≤ ε (still): oppose the predicted motion, θ̈ = M⁻¹(τ_in − Cθ̇ − G) with the brakes
                off: θ̈_i > a_ε → [−τ_max, 0], θ̈_i < −a_ε → [0, τ_max], else [−τ_max, τ_max]
                (the brake holds a still joint either way).

The displayable forces are the image Jᵀ·box. The controller returns the signed brake torque

    τ* = argmin_{lo ≤ τ ≤ hi} ‖S (Jᵀ τ − F_d)‖²         (weight W = SᵀS, default S = I)

(joints the caller marks ``free`` are held at τ_i = 0: released), solved exactly by enumerating
the 27 active-set patterns of the 3-variable box (each variable at
its lower bound, its upper bound or free; the free ones from the reduced normal equations) and
keeping the best feasible candidate. The problem is convex and τ = 0 is always feasible, so the
result is the global optimum and never worse than releasing the brakes: ‖S(Jᵀτ* − F_d)‖ ≤ ‖S F_d‖.
A non-finite input gives τ = 0 (brakes released).

Choice of ε (``STILL_EPS``): a 14-bit encoder resolves q = 2π/16384 = 3.8e-4 rad, so a velocity
estimated over a 0.1 s window has a quantum of q/0.1 s = 3.8e-3 rad/s; below about half of that a
joint cannot be told from a still one. ε = 2e-3 rad/s (≈ 0.1 mm/s at the handle through
J ≈ 15 rad/m). a_ε = ε/dt (2 rad/s² at 1 kHz): a prediction below it would not take the joint
out of the still band within one cycle. Inside the band (0 < |θ̇_i| ≤ ε) the command may have the
sign of θ̇_i, so the commanded power there is bounded by ε τ_max (0.5 mW), not zero; a physical
brake still only dissipates — its torque direction is set by the motion.

The user torque τ_in is an argument, so the caller chooses the observer's estimate (sensorless)
or the true force (the paper's "force sensor" baseline, Fig. 5): ``compare_inputs`` runs both on
the same state. While every joint moves, τ* does not depend on the user force at all (only the
still joints' intervals use it), so the two differ only where joints stick — or through a scene
whose F_d depends on the user force (surface mode).

Scenes (``estimator.scenes``) need the pose: a scene is a pure ``(t, x, ẋ, F_user) -> (F_d, S)``
and the controller takes the weight as an optional fifth argument. Wiring into ControlStep (the
step already has x and J⁻¹θ̇ before the controller runs)::

    if self.scene is not None:
        F_d, S = self.scene(meas.t, x, mat3.matvec(terms.Jinv, qd), F_hat)
    tau_cmd = self.controller(terms, F_hat, F_d, tau_hat, S)     # S = None without a scene

so Telemetry.F_d records the scene's desired force. ``scene_control`` is the same cycle as a
function, for runners that do not go through ControlStep.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from . import mat3
from ._jit import njit
from .dynamics import JointTerms
from .mat3 import ZERO3
from .params import DeviceParams

#: still band of the joint rate [rad/s] (see module docstring)
STILL_EPS = 2e-3
#: default control period [s]; sets a_ε = ε/dt
DT = 1e-3
#: default weight of the normal error relative to the tangential one in surface mode
NORMAL_WEIGHT = 1e4

IDENTITY = mat3.IDENTITY
_NOT_FREE = (False, False, False)
# a reduced system whose det(Q_FF) is below this fraction of Π Q_ii is treated as singular
_SING = 1e-13
# relative tolerance for a free variable to count as inside its bounds (it is then clipped)
_FEAS = 1e-9


@njit
def box_lsq(A: tuple, b: tuple, lo: tuple, hi: tuple) -> tuple:
    """Exact min ‖A τ − b‖² over lo ≤ τ ≤ hi (A flat row-major 3×3): returns (τ, cost).

    Enumerates the 27 patterns (lower / upper / free per variable). For a pattern, the free
    variables solve Q_FF τ_F = c_F − Q_FB τ_B (Q = AᵀA, c = Aᵀb); written as one 3×3 system whose
    fixed rows are identity rows, so every pattern is the same Cramer solve (plus one refinement
    step). Infeasible or
    singular patterns are skipped; the cheapest feasible candidate is the optimum.
    """
    Q = mat3.AtA(A)
    c = mat3.matTvec(A, b)
    best = math.inf
    b0, b1, b2 = 0.0, 0.0, 0.0
    # scratch reused by every pattern (a list or array made per pattern is a heap allocation:
    # they were most of this function's time)
    v = np.zeros(3)
    free = np.zeros(3, dtype=np.bool_)
    R = np.zeros(9)
    r = np.zeros(3)
    tc = np.zeros(3)
    # the all-free pattern (p = 26) first: if its solution is inside the box it is the optimum
    # of this convex problem and the other 26 patterns need not be tried
    for p in (26, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21,
              22, 23, 24, 25):
        s = (p % 3, (p // 3) % 3, p // 9)  # 0 lower, 1 upper, 2 free
        for i in range(3):
            v[i] = 0.0
            free[i] = False
            r[i] = 0.0
        for k in range(9):
            R[k] = 0.0
        for i in range(3):
            if s[i] == 0:
                v[i] = lo[i]
            elif s[i] == 1:
                v[i] = hi[i]
            else:
                free[i] = True
        # masked system R τ = r
        hadamard = 1.0
        for i in range(3):
            if free[i]:
                r[i] = c[i]
                hadamard *= Q[4 * i]
                for j in range(3):
                    if free[j]:
                        R[3 * i + j] = Q[3 * i + j]
                    else:
                        r[i] -= Q[3 * i + j] * v[j]
            else:
                R[4 * i] = 1.0
                r[i] = v[i]
        Rt = (R[0], R[1], R[2], R[3], R[4], R[5], R[6], R[7], R[8])
        d = mat3.det(Rt)
        if not abs(d) > _SING * hadamard:
            continue
        Ri = mat3.inv(Rt)
        t = mat3.matvec(Ri, (r[0], r[1], r[2]))
        # one step of refinement with the residual from A itself (corrected semi-normal
        # equations): brings the error from cond(A)² ε down to about cond(A) ε
        e = mat3.matvec(A, t)
        g = mat3.matTvec(A, (b[0] - e[0], b[1] - e[1], b[2] - e[2]))
        dt = mat3.matvec(Ri, (g[0] if free[0] else 0.0, g[1] if free[1] else 0.0,
                              g[2] if free[2] else 0.0))
        ok = True
        inside = True
        for i in range(3):
            tc[i] = t[i] + dt[i]
        for i in range(3):
            if not free[i]:
                tc[i] = v[i]  # exactly on its bound (the inverse's identity rows may round)
            else:
                tol = _FEAS * max(abs(lo[i]), abs(hi[i]), 1e-300)
                if not (lo[i] - tol <= tc[i] <= hi[i] + tol):
                    ok = False
                    break
                if not (lo[i] <= tc[i] <= hi[i]):
                    inside = False
                tc[i] = min(max(tc[i], lo[i]), hi[i])
        if not ok:
            continue
        e = mat3.matvec(A, (tc[0], tc[1], tc[2]))
        cost = (e[0] - b[0]) ** 2 + (e[1] - b[1]) ** 2 + (e[2] - b[2]) ** 2
        if cost < best:
            best = cost
            b0, b1, b2 = tc[0], tc[1], tc[2]
        if p == 26 and inside:
            break  # interior optimum (see above)
    return (b0, b1, b2), best


@njit
def admissible_box(qd: tuple, M: tuple, Cqd: tuple, G: tuple, tau_in: tuple, tmax: float,
                   eps: float, acc_eps: float) -> tuple:
    """(lo, hi) of the brake torques at this state (module docstring)."""
    still = abs(qd[0]) <= eps or abs(qd[1]) <= eps or abs(qd[2]) <= eps
    acc = ZERO3
    if still:
        acc = mat3.solve(M, (tau_in[0] - Cqd[0] - G[0], tau_in[1] - Cqd[1] - G[1],
                             tau_in[2] - Cqd[2] - G[2]))
    lo = [0.0, 0.0, 0.0]
    hi = [0.0, 0.0, 0.0]
    for i in range(3):
        w = qd[i]
        if abs(w) <= eps:
            w = acc[i]
            if abs(w) <= acc_eps:
                w = 0.0
        if w > 0.0:
            lo[i] = -tmax
        elif w < 0.0:
            hi[i] = tmax
        else:
            lo[i] = -tmax
            hi[i] = tmax
    return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])


@njit
def force_approx_kernel(qd: tuple, J: tuple, M: tuple, Cqd: tuple, G: tuple, tau_in: tuple,
                        F_d: tuple, S: tuple, tmax: float, eps: float, acc_eps: float,
                        free: tuple = (False, False, False)) -> tuple:
    """τ* of the module docstring, one call per cycle; ``free`` joints are held at τ = 0."""
    lo, hi = admissible_box(qd, M, Cqd, G, tau_in, tmax, eps, acc_eps)
    if free[0] or free[1] or free[2]:
        lo = (0.0 if free[0] else lo[0], 0.0 if free[1] else lo[1], 0.0 if free[2] else lo[2])
        hi = (0.0 if free[0] else hi[0], 0.0 if free[1] else hi[1], 0.0 if free[2] else hi[2])
    A = mat3.matmul(S, mat3.transpose(J))
    tau, _ = box_lsq(A, mat3.matvec(S, F_d), lo, hi)
    return tau


def displayed_force(J: mat3.Mat3, tau: mat3.Vec3) -> mat3.Vec3:
    """Device force on the handle F = Jᵀ τ for brake torques τ [N]."""
    return mat3.matTvec(J, tau)


def user_torque(terms: JointTerms, F_user: mat3.Vec3) -> mat3.Vec3:
    """Joint torque of a handle force, τ_in = J⁻ᵀ F [N·m]."""
    return mat3.matTvec(terms.Jinv, F_user)


def surface_weight(n: mat3.Vec3, weight: float = NORMAL_WEIGHT) -> mat3.Mat3:
    """S = I + (√w − 1) n nᵀ: W = SᵀS = diag(w, 1, 1) in an (n, t1, t2) basis (n unit)."""
    if not weight > 0 or not math.isfinite(weight):
        raise ValueError(f"normal weight must be a finite number > 0, got {weight!r}")
    nn = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    if not nn > 0 or not math.isfinite(nn):
        raise ValueError(f"surface normal must be a finite non-zero vector, got {n!r}")
    return surface_weight_kernel(float(n[0]), float(n[1]), float(n[2]), float(weight))


@njit
def surface_weight_kernel(n0: float, n1: float, n2: float, weight: float) -> tuple:
    """``surface_weight`` without the checks, compiled (the compiled cycle's sphere calls it)."""
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    u = (n0 / nn, n1 / nn, n2 / nn)
    k = math.sqrt(weight) - 1.0
    return ((1.0 + k * u[0] * u[0]), (0.0 + k * u[0] * u[1]), (0.0 + k * u[0] * u[2]),
            (0.0 + k * u[1] * u[0]), (1.0 + k * u[1] * u[1]), (0.0 + k * u[1] * u[2]),
            (0.0 + k * u[2] * u[0]), (0.0 + k * u[2] * u[1]), (1.0 + k * u[2] * u[2]))


class ForceApproximation:
    """The controller ControlStep calls: ``(terms, F_user, F_d, tau_user, S=None, free=None) -> τ``
    (``free``: joints held at τ = 0, released).

    ``tau_user`` (J⁻ᵀ F_user) sets the predicted motion of still joints; ``F_user`` itself is
    not needed here (it is for scenes that depend on it). ``S`` is an optional weight square
    root (flat 3×3, ``surface_weight``); None is the unweighted least squares.
    """

    #: it re-optimises the other joints when some are released (control_step.ReleasingController)
    releases_joints = True

    def __init__(self, params: DeviceParams, eps: float = STILL_EPS, dt: float = DT,
                 acc_eps: float | None = None) -> None:
        tmax = float(params.brake_max_torque)
        if not (tmax >= 0 and math.isfinite(tmax)):
            raise ValueError(f"brake_max_torque must be finite and ≥ 0 N·m, got {tmax!r}")
        if not (eps >= 0 and math.isfinite(eps)):
            raise ValueError(f"still band eps must be finite and ≥ 0 rad/s, got {eps!r}")
        if not dt > 0:
            raise ValueError(f"control period dt must be > 0 s, got {dt!r}")
        self.tmax = tmax
        self.eps = float(eps)
        self.acc_eps = float(eps / dt if acc_eps is None else acc_eps)
        if not (self.acc_eps >= 0 and math.isfinite(self.acc_eps)):
            raise ValueError(f"acc_eps must be finite and ≥ 0 rad/s², got {acc_eps!r}")

    def box(self, terms: JointTerms, tau_user: mat3.Vec3) -> tuple[mat3.Vec3, mat3.Vec3]:
        """Admissible (lo, hi) brake torques at this state [N·m]."""
        return admissible_box(terms.theta_dot, terms.M, terms.Cqd, terms.G, tuple(tau_user),
                              self.tmax, self.eps, self.acc_eps)

    def __call__(self, terms: JointTerms, F_user: mat3.Vec3, F_d: mat3.Vec3,
                 tau_user: mat3.Vec3, S: mat3.Mat3 | None = None,
                 free: tuple[bool, bool, bool] | None = None) -> mat3.Vec3:
        return force_approx_kernel(terms.theta_dot, terms.J, terms.M, terms.Cqd, terms.G,
                                   tuple(tau_user), tuple(F_d), IDENTITY if S is None else S,
                                   self.tmax, self.eps, self.acc_eps,
                                   _NOT_FREE if free is None else free)


#: a scene: (t, x, ẋ, F_user) -> (F_d, S or None); see estimator.scenes
SceneFn = Callable[[float, mat3.Vec3, mat3.Vec3, mat3.Vec3], tuple]


def scene_control(controller: ForceApproximation, scene: SceneFn, terms: JointTerms, t: float,
                  x: mat3.Vec3, F_user: mat3.Vec3, tau_user: mat3.Vec3 | None = None,
                  free: tuple[bool, bool, bool] | None = None) -> tuple[mat3.Vec3, mat3.Vec3]:
    """One cycle with a scene: (τ, F_d). ẋ = J⁻¹θ̇; τ_user defaults to J⁻ᵀ F_user; ``free``
    joints released."""
    xdot = mat3.matvec(terms.Jinv, terms.theta_dot)
    F_d, S = scene(t, x, xdot, F_user)
    tu = user_torque(terms, F_user) if tau_user is None else tau_user
    return controller(terms, F_user, F_d, tu, S, free), F_d


def compare_inputs(controller: ForceApproximation, scene: SceneFn, terms: JointTerms, t: float,
                   x: mat3.Vec3, F_est: mat3.Vec3, F_true: mat3.Vec3,
                   tau_est: mat3.Vec3 | None = None,
                   free: tuple[bool, bool, bool] | None = None) -> tuple[mat3.Vec3, mat3.Vec3]:
    """Displayed forces Jᵀτ at one state with the estimated and with the true user force.

    Both runs see the same state (terms, x, t) and release the same ``free`` joints; the scene is
    re-evaluated with each force, so a surface scene's F_d follows its input too. ``tau_est``
    defaults to J⁻ᵀ F_est (pass the observer's τ̂, and the joints ControlStep released, to use
    exactly what ControlStep used).
    """
    tau_e, _ = scene_control(controller, scene, terms, t, x, F_est, tau_est, free)
    tau_t, _ = scene_control(controller, scene, terms, t, x, F_true, None, free)
    return displayed_force(terms.J, tau_e), displayed_force(terms.J, tau_t)


def output_error_pct(F_disp_est: np.ndarray, F_disp_true: np.ndarray) -> float:
    """Controller output error when the estimate replaces the true force [%].

    100 · mean‖F_est − F_true‖ / mean‖F_true‖ over the samples (N×3 arrays of displayed
    forces); nan if the true output is zero throughout.
    """
    a = np.asarray(F_disp_est, dtype=float)
    b = np.asarray(F_disp_true, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"expected two N×3 arrays of the same shape, got {a.shape} and {b.shape}")
    den = float(np.mean(np.linalg.norm(b, axis=1))) if len(b) else 0.0
    if den == 0.0:
        return math.nan
    return 100.0 * float(np.mean(np.linalg.norm(a - b, axis=1))) / den
