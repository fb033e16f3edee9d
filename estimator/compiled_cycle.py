"""The compiled cycle: one numba call per ControlStep for the joint-state estimators.

``ControlStep.step`` in Python calls a dozen small compiled kernels and builds a named tuple
around each result; a call into numba costs 2–5 µs to unbox its arguments and about 1 µs per
array it returns, so that glue, not the arithmetic, was most of the cycle (``auto``: 170 µs a
cycle, 75 µs of it the IMM's own arithmetic). This module runs the same stages, calling the
same kernels in the same order, inside one compiled function on one flat state array:

    FK (warm start, else from HOME) → model terms → still-joint guard around the estimator
    (``auto``'s IMM, or one jump-KF rule as a one-mode IMM: bit for bit that rule) → model
    terms at the new rate → scene → force approximation (and the other user-force input) →
    linear brake map → the torques the host expects → singularity, held joints, F̂'s std.

It covers the daemon's assemblies (``estimator.assembly.build_step``): a joint-state estimator
(``jkf``, ``jkf_rate``, ``jkf_brake``, ``auto``: :func:`cycle`) or a paper observer (``ndo``,
``momentum``, ``momentum_lead``) behind the Kalman velocity filter or with ideal θ̇
(:func:`cycle_observer`); no controller or ``ForceApproximation``; a built-in scene (none,
profile, wall, sphere, viscous); the linear brake map or none. Anything else — a user's
controller or scene, the hysteresis compensator, the finite-difference filter, the augmented KF —
runs the Python stages, which stay the readable reference; ``tests/test_compiled_cycle.py``
finds both equal. Every array the kernel returns is new: the step stays a pure function.
"""

from __future__ import annotations

import math

import numpy as np

from . import mat3
from ._jit import njit
from .dynamics import joint_terms
from .force_approx import STILL_EPS, force_approx_kernel, surface_weight_kernel
from .imm import META_COLS, _force_std, _imm_kernel_into
from .kinematics import OK, fk, singularity
from .params import HOME
from .step_types import Command, Telemetry

# the state array: pose, task velocity, time, the brake torques the host expects (magnitudes,
# then signed), the guard's history and still counts, the linear map's torques, the IMM's
# combined rate, held test and its kind, its combined torque, covariance and the joints it
# releases (1 + 3: asked, which), then the IMM's ages (r·L) and buffer
X, XD, T, TA, HIST, STILL, BRK, RATE, HPRE, BYB, ITAU, ICOV, IREL, AGE = (
    0, 3, 6, 7, 13, 31, 34, 37, 40, 43, 44, 47, 56, 60)
HISTORY = 6  # the guard's history per joint (observers.StillJointGuard.HISTORY)
# the telemetry block after the state: θ̇, x, τ̂, F̂, F_d, τ_cmd, singularity, F_disp, F_alt,
# F̂'s std, held, currents, then the status (0 ok, 1 FK failed, 2 model stencil left the
# workspace) and what was computed (bit 0: F_alt, 1: std, 2: held)
(O_QD, O_X, O_TAU, O_F, O_FD, O_CMD, O_DISP, O_SING, O_ALT, O_STD, O_HELD, O_CUR, O_STATUS,
 O_HAVE) = 0, 3, 6, 9, 12, 15, 18, 21, 22, 25, 28, 31, 34, 35
N_OUT = 36
# scene codes
SCENE_NONE, SCENE_GIVEN, SCENE_WALL, SCENE_SPHERE, SCENE_VISCOUS = 0, 1, 2, 3, 4
# the int table: state size, IMM buffer offset, r, L, controller?, user force from the sensor?,
# brake map?, scene code, guard window, force std?, the IMM's four flags, then where the float
# table holds the model's and the geometry's tuples, the IMM's float table and its Q (offset,
# length), and from I_META on the IMM's int table (r × META_COLS)
(I_NS, I_BUF, I_R, I_L, I_CTRL, I_SENSOR, I_MAP, I_SCENE, I_WIN, I_STD, I_FL, I_PO, I_GO, I_IPO,
 I_IPN, I_QO, I_QN, I_META) = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 14, 15, 16, 17, 18, 19, 20
# the float table: dt, tmax, eps, acc_eps, map's t_max and k, std scale, brake sigma, then the
# scene's numbers (wall: point, normal, S (9), weight, margin, damping; sphere: centre, radius,
# inside, weight, margin, damping; viscous: b), then the tables above
(F_DT, F_TMAX, F_EPS, F_ACC, F_MT, F_MK, F_SSCALE, F_BSIG, F_SC) = range(9)
N_SCENE = 18  # the scene's slots
# (one int and one float array: a numba call pays per argument, most for tuples)


@njit
def _surface(n: tuple, F_user: tuple, xdot: tuple, in_contact: bool, S: tuple, damping: float):
    """``scenes.surface_target``: (F_d, S, weighted?)."""
    if not in_contact:
        return mat3.ZERO3, mat3.IDENTITY, False
    mag = max(0.0, -mat3.dot(n, F_user))
    if damping > 0.0:
        mag += damping * max(0.0, -mat3.dot(n, xdot))
    if not mag > 0.0:
        return mat3.ZERO3, mat3.IDENTITY, False
    return (mag * n[0], mag * n[1], mag * n[2]), S, True


@njit
def _scene(code: int, fp, x: tuple, xdot: tuple, F_user: tuple, F_d: tuple):
    """The built-in scenes of ``estimator.scenes`` (the same arithmetic): (F_d, S)."""
    s = F_SC
    if code == SCENE_WALL:
        p = (fp[s], fp[s + 1], fp[s + 2])
        n = (fp[s + 3], fp[s + 4], fp[s + 5])
        S = (fp[s + 6], fp[s + 7], fp[s + 8], fp[s + 9], fp[s + 10], fp[s + 11], fp[s + 12],
             fp[s + 13], fp[s + 14])
        dist = n[0] * (x[0] - p[0]) + n[1] * (x[1] - p[1]) + n[2] * (x[2] - p[2])
        Fd, Sw, _ = _surface(n, F_user, xdot, dist <= fp[s + 16], S, fp[s + 17])
        return Fd, Sw
    if code == SCENE_SPHERE:
        c = (fp[s], fp[s + 1], fp[s + 2])
        radius, inside, weight, margin, damping = fp[s + 3], fp[s + 4] != 0.0, fp[s + 5], fp[s + 6], fp[s + 7]
        d = (x[0] - c[0], x[1] - c[1], x[2] - c[2])
        r = mat3.norm(d)
        if r == 0.0:
            return mat3.ZERO3, mat3.IDENTITY
        u = (d[0] / r, d[1] / r, d[2] / r)
        if inside:
            n = (-u[0], -u[1], -u[2])
            dist = radius - r
        else:
            n = u
            dist = r - radius
        if dist > margin:
            return mat3.ZERO3, mat3.IDENTITY
        Fd, Sw, _ = _surface(n, F_user, xdot, True, surface_weight_kernel(n[0], n[1], n[2], weight), damping)
        return Fd, Sw
    if code == SCENE_VISCOUS:
        b = fp[s]
        return (-b * xdot[0], -b * xdot[1], -b * xdot[2]), mat3.IDENTITY
    return F_d, mat3.IDENTITY  # no scene, or a desired force of time given by the caller


@njit
def _expected(mag: tuple, qd: tuple, cmd: tuple, eps: float) -> tuple:
    """``ControlStep._expected_torque``."""
    out = [0.0, 0.0, 0.0]
    for i in range(3):
        if abs(qd[i]) > eps:
            out[i] = -mag[i] if qd[i] > 0.0 else mag[i]
        elif cmd[i] != 0.0:
            out[i] = mag[i] if cmd[i] > 0.0 else -mag[i]
    return (out[0], out[1], out[2])


@njit
def _v3(a, i: int) -> tuple:
    return (a[i], a[i + 1], a[i + 2])


@njit
def _fk_from(theta: tuple, x0: tuple, G: tuple):
    return fk(theta, x0, 1e-11, 50, G)


@njit
def _pose(state, theta: tuple, dt: float, G: tuple) -> tuple:
    """(status, x, J): FK warm-started from the last pose moved on by its velocity over ``dt``,
    else (a bad warm start, e.g. after a gap in the data) from home."""
    xp = _v3(state, X)
    vp = _v3(state, XD)
    st, x, J, _ = _fk_from(theta, (xp[0] + dt * vp[0], xp[1] + dt * vp[1], xp[2] + dt * vp[2]), G)
    if st != OK:
        st, x, J, _ = _fk_from(theta, HOME, G)
    return st, x, J


@njit
def _model_tables(it, fp) -> tuple:
    """The model's and the geometry's tuples (``dynamics.model_tuple``, ``kinematics.geometry``)
    from the float table."""
    a = it[I_PO]
    P = (fp[a], fp[a + 1], fp[a + 2], fp[a + 3], fp[a + 4], fp[a + 5], fp[a + 6])
    a = it[I_GO]
    G = (fp[a], fp[a + 1], fp[a + 2], fp[a + 3], fp[a + 4], fp[a + 5], fp[a + 6], fp[a + 7],
         fp[a + 8], fp[a + 9], fp[a + 10], fp[a + 11], fp[a + 12])
    return P, G


@njit
def _guard_output(state, new, still, s: tuple, ta, w: int) -> tuple:
    """``observers.StillJointGuard``'s output: a still joint's estimate is its last moving one
    extrapolated over the ``w`` newest (slope), clipped to ±|τ_a| around the inner estimate ``s``;
    a moving joint's is ``s``, pushed into its history. Writes the history and still counts."""
    out = [0.0, 0.0, 0.0]
    for i in range(3):
        hb = HIST + HISTORY * i
        if still[i]:
            n = state[STILL + i] + 1.0
            last = state[hb + HISTORY - 1]
            prior = last + (last - state[hb + HISTORY - 1 - w]) / w * n
            u = abs(ta[i])
            out[i] = min(max(prior, s[i] - u), s[i] + u)
            new[STILL + i] = n
        else:
            out[i] = s[i]
            for k in range(HISTORY - 1):
                new[hb + k] = state[hb + k + 1]
            new[hb + HISTORY - 1] = s[i]
            new[STILL + i] = 0.0
    return (out[0], out[1], out[2])


@njit
def _tail(new, o: int, t: float, it, fp, x: tuple, J: tuple, Jinv: tuple, M: tuple, Cqd: tuple, Gv: tuple,
          qd: tuple, tau_hat: tuple, free: tuple, F_d: tuple, force: tuple, have_force: bool) -> int:
    """The stages after the estimator (ControlStep's 5 and 6, and the telemetry): scene and force
    approximation, the other user-force input, the linear brake map, the torques the host expects
    next, the held joints; writes ``new`` (telemetry at ``o``), returns the "computed" bits."""
    ctrl = it[I_CTRL] != 0
    eps = fp[F_EPS]
    F_hat = mat3.matTvec(J, tau_hat)
    xdot = mat3.matvec(Jinv, qd)
    tau_cmd = mat3.ZERO3
    F_disp = mat3.ZERO3
    Fd_out = F_d
    have = 0
    if ctrl:
        code = it[I_SCENE]
        tmax, acc = fp[F_TMAX], fp[F_ACC]
        sensor = it[I_SENSOR] != 0
        # the main input and the other one (the same state, for the telemetry)
        Fm = force if sensor else F_hat
        Fd_out, S = _scene(code, fp, x, xdot, Fm, F_d)
        tu = mat3.matTvec(Jinv, Fm) if sensor else tau_hat
        tau_cmd = force_approx_kernel(qd, J, M, Cqd, Gv, tu, Fd_out, S, tmax, eps, acc, free)
        F_disp = mat3.matTvec(J, tau_cmd)
        if have_force:
            Fa = F_hat if sensor else force
            Fd_a, Sa = _scene(code, fp, x, xdot, Fa, Fd_out)
            tua = tau_hat if sensor else mat3.matTvec(Jinv, Fa)
            tau_alt = force_approx_kernel(qd, J, M, Cqd, Gv, tua, Fd_a, Sa, tmax, eps, acc, free)
            F_alt = mat3.matTvec(J, tau_alt)
            for i in range(3):
                new[o + O_ALT + i] = F_alt[i]
            have |= 1
    mag = (abs(tau_cmd[0]), abs(tau_cmd[1]), abs(tau_cmd[2]))
    if it[I_MAP] != 0:
        tm, km = fp[F_MT], fp[F_MK]
        mag = (min(mag[0], tm), min(mag[1], tm), min(mag[2], tm))
        for i in range(3):
            new[BRK + i] = mag[i]
            new[o + O_CUR + i] = km * min(abs(tau_cmd[i]), tm)
        signed = _expected(mag, qd, tau_cmd, STILL_EPS)
    else:
        signed = tau_cmd
    for i in range(3):
        new[TA + i] = mag[i]
        new[TA + 3 + i] = signed[i]
    if ctrl:
        have |= 4
        for i in range(3):
            new[o + O_HELD + i] = 1.0 if new[STILL + i] > 0.0 else 0.0
    for i in range(3):
        new[X + i] = x[i]
        new[XD + i] = xdot[i]
    new[T] = t
    vals = (qd, x, tau_hat, F_hat, Fd_out, tau_cmd, F_disp)
    for j in range(7):
        v = vals[j]
        for i in range(3):
            new[o + 3 * j + i] = v[i]
    new[o + O_SING] = singularity(J, Jinv)
    return have


@njit
def cycle(state, t: float, theta: tuple, F_d: tuple, force: tuple, have_force: bool, it, fp):
    """One cycle (module docstring): the new state array with the telemetry block after it."""
    P, G = _model_tables(it, fp)
    ipar = fp[it[I_IPO]:it[I_IPO] + it[I_IPN]]
    Q = fp[it[I_QO]:it[I_QO] + it[I_QN]]
    flags = (it[I_FL], it[I_FL + 1], it[I_FL + 2], it[I_FL + 3])
    meta = it[I_META:I_META + META_COLS * it[I_R]].reshape((it[I_R], META_COLS))
    ns = it[I_NS]
    b0 = it[I_BUF]
    r = it[I_R]
    L = it[I_L]
    ctrl = it[I_CTRL] != 0
    dtn = fp[F_DT]
    new = np.empty(ns + N_OUT)
    o = ns  # telemetry offset
    for k in range(N_OUT):
        new[o + k] = 0.0
    dt = t - state[T]
    h = dtn * max(1.0, float(round(dt / dtn)))
    qd0 = _v3(state, RATE)
    st, x, J = _pose(state, theta, dt, G)
    if st != OK:
        new[o + O_STATUS] = 1.0
        return new
    st, Jinv, M, Cqd, _, Gv, _ = joint_terms(theta, qd0, x, J, P, G)
    if st != OK:
        new[o + O_STATUS] = 2.0
        return new
    # the still-joint guard (observers.StillJointGuard) around the IMM; the IMM's held()
    ta = state[TA:TA + 6]
    k0 = 3 if state[BYB] == 0.0 else 0
    still = [False, False, False]
    fed = np.empty(6)
    for i in range(6):
        fed[i] = ta[i]
    if ctrl:
        for i in range(3):
            still[i] = state[HPRE + i] != 0.0 and ta[k0 + i] != 0.0
            if still[i]:
                fed[i] = 0.0
                fed[3 + i] = 0.0
    buf = state[b0:ns]
    age = state[AGE:AGE + r * L].astype(np.int64).reshape((r, L))
    # the IMM's own part written by its kernel straight into the new state
    age2, s, rate, cov, held_pre, by_belief, release, doubt = _imm_kernel_into(
        buf, age, meta, ipar, Q, flags, theta, M, J, Jinv, Cqd, Gv, _v3(fed, 0), _v3(fed, 3), True,
        qd0, h, new[b0:ns])
    for k in range(b0):
        new[k] = state[k]
    new[AGE:AGE + r * L] = age2.reshape(-1).astype(np.float64)
    tau_hat = s
    if ctrl:
        tau_hat = _guard_output(state, new, still, s, ta, it[I_WIN])
    for i in range(3):
        new[RATE + i] = rate[i]
        new[HPRE + i] = 1.0 if held_pre[i] else 0.0
    new[BYB] = 1.0 if by_belief else 0.0
    for i in range(3):
        new[ITAU + i] = s[i]
        new[IREL + 1 + i] = 1.0 if doubt[i] else 0.0
    for i in range(9):
        new[ICOV + i] = cov[i]
    new[IREL] = 1.0 if release else 0.0
    qd = rate  # the estimator has just updated θ̇: the rest of the cycle uses it
    st, Jinv, M, Cqd, _, Gv, _ = joint_terms(theta, qd, x, J, P, G)
    if st != OK:
        new[o + O_STATUS] = 2.0
        return new
    any_free = ctrl and release and (doubt[0] or doubt[1] or doubt[2])
    free = doubt if any_free else (False, False, False)
    have = _tail(new, ns, t, it, fp, x, J, Jinv, M, Cqd, Gv, qd, tau_hat, free, F_d, force, have_force)
    if it[I_STD] != 0:
        have |= 2
        hh = (new[o + O_HELD] != 0.0, new[o + O_HELD + 1] != 0.0, new[o + O_HELD + 2] != 0.0)
        std = _force_std(cov, J, hh[0], hh[1], hh[2], abs(state[TA]), abs(state[TA + 1]),
                         abs(state[TA + 2]), fp[F_SSCALE], fp[F_BSIG])
        for i in range(3):
            new[o + O_STD + i] = std[i]
    new[o + O_HAVE] = float(have)
    return new


# ------------------------------------------------------------------ the paper observers' cycle
# the state array after BRK: the velocity filter's (θ, θ̇, P11, P12, P22) per joint, then the
# observer's state (ndo: z; momentum: S, r, β of the previous sample; momentum_lead: S, r, prev)
VEL, OBS, NS_VEL = 37, 52, 61
# observer and velocity-filter codes (in the int table's I_R and I_L slots)
OBS_NDO, OBS_MOMENTUM, OBS_LEAD = 0, 1, 2
VEL_IDEAL, VEL_KALMAN = 0, 1
# their numbers, from the float table's I_IPO offset: gain, c_d, the filter's q, r, dt, Q11, Q12, Q22
G_GAIN, G_CD, G_Q, G_R, G_DT, G_Q11, G_Q12, G_Q22 = range(8)
TWO_PI = 2.0 * math.pi


@njit
def _remainder(x: float, y: float) -> float:
    """``math.remainder`` (IEEE 754 remainder, CPython's algorithm: exact), which numba lacks."""
    absx, absy = abs(x), abs(y)
    m = np.fmod(absx, absy)
    c = absy - m
    if m < c:
        r = m
    elif m > c:
        r = -c
    else:  # half-way: the even multiple
        r = m - 2.0 * np.fmod(0.5 * (absx - m), absy)
    return math.copysign(1.0, x) * r


@njit
def _kalman_joint(vs, i: int, new, z: float, T: float, Q11: float, Q12: float, Q22: float, R: float) -> float:
    """``kalman._joint_step`` on joint i's slots (read from ``vs``, written to ``new``): its rate."""
    b = VEL + 5 * i
    th, w, p11, p12, p22 = vs[b], vs[b + 1], vs[b + 2], vs[b + 3], vs[b + 4]
    th = th + T * w
    p11, p12, p22 = p11 + T * (2.0 * p12 + T * p22) + Q11, p12 + T * p22 + Q12, p22 + Q22
    y = _remainder(z - th, TWO_PI)
    S = p11 + R
    k1, k2 = p11 / S, p12 / S
    a = 1.0 - k1
    new[b] = th + k1 * y
    new[b + 1] = w + k2 * y
    new[b + 2] = a * a * p11 + k1 * k1 * R
    new[b + 3] = a * (p12 - k2 * p11) + k1 * k2 * R
    new[b + 4] = k2 * (k2 * p11 - 2.0 * p12) + p22 + k2 * k2 * R
    return new[b + 1]


@njit
def _observer(kind: int, gp, st, new, M: tuple, Cqd: tuple, CcorT: tuple, Gv: tuple, qd: tuple,
              tau_a: tuple, dt: float) -> tuple:
    """``observers.NDO`` / ``MomentumObserver`` / ``MomentumLeadObserver``.step (the same
    arithmetic) on the state at OBS (read from ``st``, written to ``new``): τ̂."""
    o = OBS
    cd = gp[G_CD]
    if kind == OBS_NDO:
        c = gp[G_GAIN]
        p = (c * qd[0], c * (qd[0] + qd[1]), c * (qd[0] + qd[1] + qd[2]))
        Mi = mat3.inv(M)
        r0 = (Mi[0], Mi[1], Mi[2])
        r1 = (r0[0] + Mi[3], r0[1] + Mi[4], r0[2] + Mi[5])
        r2 = (r1[0] + Mi[6], r1[1] + Mi[7], r1[2] + Mi[8])
        L = (c * r0[0], c * r0[1], c * r0[2], c * r1[0], c * r1[1], c * r1[2], c * r2[0], c * r2[1],
             c * r2[2])
        u = (Cqd[0] + Gv[0] - tau_a[0] - p[0], Cqd[1] + Gv[1] - tau_a[1] - p[1],
             Cqd[2] + Gv[2] - tau_a[2] - p[2])
        Lu = mat3.matvec(L, u)
        rhs = (st[o] + dt * Lu[0], st[o + 1] + dt * Lu[1], st[o + 2] + dt * Lu[2])
        A = mat3.add_diag(mat3.scale(L, dt), 1.0)
        zn = mat3.solve(A, rhs)
        for i in range(3):
            new[o + i] = zn[i]
        return (zn[0] + p[0], zn[1] + p[1], zn[2] + p[2])
    p = mat3.matvec(M, qd)
    b = (CcorT[0] - Gv[0] - cd * qd[0], CcorT[1] - Gv[1] - cd * qd[1], CcorT[2] - Gv[2] - cd * qd[2])
    if kind == OBS_MOMENTUM:
        K = gp[G_GAIN]
        inc = (dt * (tau_a[0] + 0.5 * (b[0] + st[o + 6])), dt * (tau_a[1] + 0.5 * (b[1] + st[o + 7])),
               dt * (tau_a[2] + 0.5 * (b[2] + st[o + 8])))
        k = K / (1.0 + K * dt)
        r = (k * (p[0] - st[o] - inc[0]), k * (p[1] - st[o + 1] - inc[1]), k * (p[2] - st[o + 2] - inc[2]))
        for i in range(3):
            new[o + i] = st[o + i] + inc[i] + dt * r[i]
            new[o + 3 + i] = r[i]
            new[o + 6 + i] = b[i]
        return r
    K = 1.0 / dt  # momentum_lead: K·dt = 1 on the step's own interval
    cur = (tau_a[0] + b[0] + st[o + 3], tau_a[1] + b[1] + st[o + 4], tau_a[2] + b[2] + st[o + 5])
    S = (st[o] + 0.5 * dt * (cur[0] + st[o + 6]), st[o + 1] + 0.5 * dt * (cur[1] + st[o + 7]),
         st[o + 2] + 0.5 * dt * (cur[2] + st[o + 8]))
    r = (K * (p[0] - S[0]), K * (p[1] - S[1]), K * (p[2] - S[2]))
    for i in range(3):
        new[o + i] = S[i]
        new[o + 3 + i] = r[i]
        new[o + 6 + i] = cur[i]
    return r


@njit
def cycle_observer(state, t: float, theta: tuple, theta_dot: tuple, F_d: tuple, force: tuple,
                   have_force: bool, it, fp):
    """One cycle with a velocity filter (or ideal θ̇) and a paper observer (ControlStep's stages
    for a non-joint-state estimator): the new state array with the telemetry block after it."""
    P, G = _model_tables(it, fp)
    gp = fp[it[I_IPO]:it[I_IPO] + it[I_IPN]]
    ns = it[I_NS]
    ctrl = it[I_CTRL] != 0
    dtn = fp[F_DT]
    new = np.empty(ns + N_OUT)
    for k in range(ns):
        new[k] = state[k]
    o = ns
    for k in range(N_OUT):
        new[o + k] = 0.0
    dt = t - state[T]
    h = dtn * max(1.0, float(round(dt / dtn)))
    if it[I_L] == VEL_KALMAN:
        if h == gp[G_DT]:
            Q11, Q12, Q22 = gp[G_Q11], gp[G_Q12], gp[G_Q22]
        else:  # a late or missing frame: predict over the real interval (kalman.process_noise)
            q = gp[G_Q]
            Q11, Q12, Q22 = q * math.pow(h, 3.0) / 3.0, q * math.pow(h, 2.0) / 2.0, q * h
        R = gp[G_R]
        qd = (_kalman_joint(state, 0, new, theta[0], h, Q11, Q12, Q22, R),
              _kalman_joint(state, 1, new, theta[1], h, Q11, Q12, Q22, R),
              _kalman_joint(state, 2, new, theta[2], h, Q11, Q12, Q22, R))
    else:
        qd = theta_dot
    st, x, J = _pose(state, theta, dt, G)
    if st != OK:
        new[o + O_STATUS] = 1.0
        return new
    st, Jinv, M, Cqd, CcorT, Gv, _ = joint_terms(theta, qd, x, J, P, G)
    if st != OK:
        new[o + O_STATUS] = 2.0
        return new
    # the still-joint guard (observers.StillJointGuard): still = |θ̇| ≤ eps with a brake torque
    ta = (state[TA + 3], state[TA + 4], state[TA + 5])  # the signed torques the host expects
    still = [False, False, False]
    fed = [ta[0], ta[1], ta[2]]
    if ctrl:
        for i in range(3):
            still[i] = abs(qd[i]) <= STILL_EPS and ta[i] != 0.0
            if still[i]:
                fed[i] = 0.0
    s = _observer(it[I_R], gp, state, new, M, Cqd, CcorT, Gv, qd, (fed[0], fed[1], fed[2]), h)
    tau_hat = s
    if ctrl:
        tau_hat = _guard_output(state, new, still, s, ta, it[I_WIN])
    have = _tail(new, ns, t, it, fp, x, J, Jinv, M, Cqd, Gv, qd, tau_hat, (False, False, False), F_d,
                 force, have_force)
    new[o + O_HAVE] = float(have)
    return new


# ------------------------------------------------------------------------------------ Python side


class CompiledState:
    """ControlStep's state on the compiled path: one flat array (module docstring). Its fields
    read as :class:`~estimator.control_step.StepState`'s; ``obs`` is decoded on access."""

    __slots__ = ("buf", "_cc")

    def __init__(self, buf: np.ndarray, cc: CompiledCycle) -> None:
        self.buf = buf
        self._cc = cc

    @property
    def x(self) -> mat3.Vec3:
        b = self.buf
        return (float(b[X]), float(b[X + 1]), float(b[X + 2]))

    @property
    def xdot(self) -> mat3.Vec3:
        b = self.buf
        return (float(b[XD]), float(b[XD + 1]), float(b[XD + 2]))

    @property
    def t(self) -> float:
        return float(self.buf[T])

    @property
    def tau_applied(self) -> tuple:
        """As the Python stages keep it: magnitudes and signed torques for ``auto``, magnitudes for
        ``jkf_brake``, signed torques for the other rules."""
        v = tuple(self.buf[TA:TA + 6].tolist())
        kind = self._cc.brake_input
        return v if kind == "both" else (v[:3] if kind == "magnitudes" else v[3:])

    @property
    def vel(self) -> tuple | None:
        """The velocity filter's state (``kalman.KalmanVelocity``'s), None without one."""
        cc = self._cc
        if cc.kind != "observer" or cc.step_.velocity is None:
            return None
        v = self.buf[VEL:VEL + 15].tolist()
        return tuple(tuple(v[5 * i:5 * i + 5]) for i in range(3))

    @property
    def brake(self) -> mat3.Vec3 | None:
        return tuple(self.buf[BRK:BRK + 3].tolist()) if self._cc.has_map else None

    @property
    def obs(self):
        return self._cc.decode_obs(self.buf)


class CompiledCycle:
    """The tables of one ControlStep's compiled cycle, and its Python edges (module docstring)."""

    def __init__(self, step, imm, code: int, scene_par: list[float], profile, obs_par=None) -> None:
        """``imm``: the IMM (or one rule as a one-mode IMM) of a joint-state estimator; else None and
        ``obs_par`` = (observer code, velocity code, its numbers) for a paper observer."""
        self.step_ = step
        self.imm = imm
        est = step.estimator
        self.kind = "imm" if imm is not None else "observer"
        ctrl = step.controller
        bm = step.brake_map
        self.has_map = bm is not None
        self.profile = profile
        self.guarded = ctrl is not None
        window = step.observer.window if self.guarded else 1
        fp = [step.dt, ctrl.tmax if ctrl else 0.0, ctrl.eps if ctrl else 0.0, ctrl.acc_eps if ctrl else 0.0,
              bm.t_max if bm else 0.0, bm._k if bm else 0.0, imm.config.std_scale if imm else 0.0,
              imm.config.brake_sigma if imm else 0.0]
        fp += scene_par + [0.0] * (N_SCENE - len(scene_par))
        self.P = step.dyn.P
        self.G = step.kin.G
        if imm is not None:
            from .imm import _END

            self.single = imm is not est  # one jump-KF rule as a one-mode IMM
            self.brake_input = ("both" if not self.single else
                                "magnitudes" if est.brakes_in_model else "signed")
            r, L = len(imm.modes), imm.L
            self.b0 = AGE + r * L
            self.ns = self.b0 + imm.size
            parts, flags, meta = (self.P, self.G, imm._fpar, imm._Q), imm._flags, imm._meta
            std = not self.single
            assert int(imm._meta[-1, _END]) + 2 * r == imm.size
        else:
            self.single, self.brake_input = False, "signed"
            r, L = obs_par[0], obs_par[1]  # the observer's and the velocity filter's codes
            self.b0 = self.ns = NS_VEL
            parts, flags, std = (self.P, self.G, obs_par[2], ()), (0, 0, 0, 0), False
            meta = np.zeros((0, META_COLS))
        offs = []
        for part in parts:
            offs += [len(fp), len(part)]
            fp += [float(v) for v in np.ravel(part)]
        self.fp = np.array(fp, dtype=float)
        head = [self.ns, self.b0, r, L, int(ctrl is not None), int(step.user_force == "sensor"),
                int(bm is not None), code, window, int(std), *flags,
                offs[0], offs[2], offs[4], offs[5], offs[6], offs[7]]
        assert len(head) == I_META and meta.shape[1] == META_COLS
        self.it = np.array(head + np.asarray(meta, dtype=np.int64).ravel().tolist(), dtype=np.int64)
        self.needs_force = bool(self.it[I_SENSOR]) and self.guarded
        self.Command, self.Telemetry = Command, Telemetry

    @classmethod
    def for_step(cls, step) -> CompiledCycle | None:
        """The compiled cycle of ``step``'s assembly, or None where it runs the Python stages."""
        from .force_approx import ForceApproximation
        from .hysteresis import LinearBrakeMap
        from .imm import AutoIMM, IMMConfig
        from .jump_kf import BrakeAwareJumpKF, JumpKF
        from .kalman import KalmanVelocity
        from .observers import NDO, MomentumLeadObserver, MomentumObserver, StillJointGuard
        from .scenes import ProfileScene, Sphere, Viscous, Wall

        est = step.estimator
        obs_par = None
        if type(est) is AutoIMM:
            imm = est
        elif type(est) in (JumpKF, BrakeAwareJumpKF):
            imm = AutoIMM(est.c_d, est.bits, est.dt, IMMConfig(modes=(est.name,), leave=(0.0,),
                                                               held_rule="brake", release_rule="brake"),
                          modes=(est,))
        elif type(est) in (NDO, MomentumObserver, MomentumLeadObserver):
            imm = None
            vel = step.velocity
            if vel is None:
                vcode, vpar = VEL_IDEAL, [0.0] * 6
            elif type(vel) is KalmanVelocity:
                vcode, vpar = VEL_KALMAN, [vel.q, vel.r, vel.dt, *vel._Q]
            else:
                return None
            ocode = {NDO: OBS_NDO, MomentumObserver: OBS_MOMENTUM, MomentumLeadObserver: OBS_LEAD}[type(est)]
            obs_par = (ocode, vcode, [est.gain, getattr(est, "c_d", 0.0), *vpar])
        else:
            return None
        if (imm is not None and step.velocity is not None) or (
                step.brake_map is not None and type(step.brake_map) is not LinearBrakeMap):
            return None
        ctrl = step.controller
        if ctrl is not None and (type(ctrl) is not ForceApproximation
                                 or type(step.observer) is not StillJointGuard
                                 or step.observer.eps != STILL_EPS):
            return None
        sc = step.scene if ctrl is not None else None
        code, par, profile = SCENE_NONE, [], None
        if sc is None:
            pass
        elif type(sc) is ProfileScene:
            code, profile = SCENE_GIVEN, sc.profile
        elif type(sc) is Wall:
            code = SCENE_WALL
            par = [*sc.point, *sc.normal, *sc._S, sc.normal_weight, sc.margin, sc.damping]
        elif type(sc) is Sphere:
            code = SCENE_SPHERE
            par = [*sc.center, sc.radius, float(sc.inside), sc.normal_weight, sc.margin, sc.damping]
        elif type(sc) is Viscous:
            code, par = SCENE_VISCOUS, [sc.b]
        else:
            return None
        return cls(step, imm, code, [float(v) for v in par], profile, obs_par)

    def initial_state(self, meas, x_guess) -> CompiledState:
        step = self.step_
        x, J = step.kin.fk_flat(meas.theta, x_guess)
        ideal = self.kind == "observer" and step.velocity is None
        if ideal and meas.theta_dot is None:
            raise ValueError("ideal sensing needs θ̇ in the measurement (no velocity filter)")
        qd = tuple(map(float, meas.theta_dot)) if ideal else mat3.ZERO3
        terms = step.dyn.terms(meas.theta, qd, x, J)
        xdot = mat3.matvec(terms.Jinv, qd)
        b = np.zeros(self.ns)
        b[X:X + 3] = x
        b[XD:XD + 3] = xdot
        b[T] = meas.t
        if self.kind == "observer":
            if step.velocity is not None:
                b[VEL:VEL + 15] = np.ravel(step.velocity.init(meas.theta))
            s0 = np.concatenate([np.ravel(v) for v in step.estimator.init(terms)])  # (ndo: z only)
            b[OBS:OBS + len(s0)] = s0
            return CompiledState(b, self)
        s0 = self.imm.init(terms)
        b[RATE:RATE + 3] = s0.rate
        b[HPRE:HPRE + 3] = s0.held_pre
        b[BYB] = float(s0.by_belief)
        b[AGE:self.b0] = s0.age.reshape(-1)
        b[self.b0:] = s0.buf
        return CompiledState(b, self)

    def step(self, state: CompiledState, meas, F_d):
        th = meas.theta
        theta = (float(th[0]), float(th[1]), float(th[2]))
        if self.profile is not None:
            F_d = tuple(map(float, self.profile(meas.t)))
        elif F_d is None:
            F_d = mat3.ZERO3
        else:
            F_d = (float(F_d[0]), float(F_d[1]), float(F_d[2]))
        f = meas.force
        if f is None:
            if self.needs_force:
                raise ValueError("user_force='sensor' needs a force reading in the measurement")
            force, have = mat3.ZERO3, False
        else:
            force, have = (float(f[0]), float(f[1]), float(f[2])), True
        if self.kind == "imm":
            new = cycle(state.buf, float(meas.t), theta, F_d, force, have, self.it, self.fp)
        else:
            qd = meas.theta_dot
            if qd is not None:
                qd = (float(qd[0]), float(qd[1]), float(qd[2]))
            elif self.step_.velocity is None:
                raise ValueError("ideal sensing needs θ̇ in the measurement (no velocity filter)")
            else:
                qd = mat3.ZERO3
            new = cycle_observer(state.buf, float(meas.t), theta, qd, F_d, force, have, self.it, self.fp)
        v = new[self.ns:].tolist()
        if v[O_STATUS] != 0.0:
            self._fail(v[O_STATUS], theta)
        bits = int(v[O_HAVE])
        tau_cmd = (v[15], v[16], v[17])
        tel = self.Telemetry(meas.t, th, (v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8]),
                             (v[9], v[10], v[11]), (v[12], v[13], v[14]), tau_cmd, v[21],
                             (v[18], v[19], v[20]), (v[22], v[23], v[24]) if bits & 1 else None,
                             (v[25], v[26], v[27]) if bits & 2 else None,
                             (v[28] != 0.0, v[29] != 0.0, v[30] != 0.0) if bits & 4 else None)
        return CompiledState(new, self), self.Command(tau_cmd, (v[31], v[32], v[33])), tel

    @staticmethod
    def _fail(status: float, theta: tuple) -> None:
        from .kinematics import WorkspaceError

        what = ("FK failed from the warm start and from home" if status == 1.0 else
                "the d/dt(J⁻¹) stencil leaves the workspace")
        raise WorkspaceError(f"θ = {theta} rad: {what}")

    def decode_obs(self, buf: np.ndarray):
        """The estimator's (and guard's) state as the Python stages keep it."""
        from .imm import IMMState
        from .jump_kf import JumpKFState
        from .observers import GuardState, LeadState, MomentumState, NDOState

        v = buf.tolist()
        if self.kind == "observer":
            o = OBS
            c = self.it[I_R]
            inner = (NDOState(tuple(v[o:o + 3])) if c == OBS_NDO else
                     (MomentumState if c == OBS_MOMENTUM else LeadState)(
                         tuple(v[o:o + 3]), tuple(v[o + 3:o + 6]), tuple(v[o + 6:o + 9])))
            if not self.guarded:
                return inner
            hist = tuple(tuple(v[HIST + HISTORY * i:HIST + HISTORY * (i + 1)]) for i in range(3))
            return GuardState(inner, hist, tuple(int(x) for x in v[STILL:STILL + 3]))
        imm = self.imm
        r, L = len(imm.modes), imm.L
        age = buf[AGE:self.b0].astype(np.int64).reshape(r, L)
        ib = buf[self.b0:self.ns].copy()
        rel = v[IREL] != 0.0
        inner = IMMState(ib, age, tuple(v[ITAU:ITAU + 3]), tuple(v[RATE:RATE + 3]), tuple(v[ICOV:ICOV + 9]),
                         tuple(x != 0.0 for x in v[HPRE:HPRE + 3]), v[BYB] != 0.0,
                         tuple(x != 0.0 for x in v[IREL + 1:IREL + 4]) if rel else None)
        if self.single:
            from .imm import _B, _C, _D, _END, _P, _Z

            m, o = imm.modes[0], imm._meta[0]
            n = m.n
            inner = JumpKFState(ib[o[_Z]:o[_P]], ib[o[_P]:o[_D]].reshape(n, n),
                                ib[o[_D]:o[_B]].reshape(L, n, 3), ib[o[_B]:o[_C]].reshape(L, 3),
                                ib[o[_C]:o[_END]].reshape(L, 3, 3), age[0],
                                int(imm.jumps(inner)[0]))
        if not self.guarded:
            return inner
        hist = tuple(tuple(v[HIST + HISTORY * i:HIST + HISTORY * (i + 1)]) for i in range(3))
        return GuardState(inner, hist, tuple(int(x) for x in v[STILL:STILL + 3]))
