"""Augmented Kalman filter with jump detection: the model-based estimator for encoder sensing.

The augmented filter (``estimator.augmented_kf``: z = [θ, θ̇, d], d the user's input, a slow random walk,
the device model and the commanded brake torque as the process) is accurate while the user's
torque varies slowly, but a slow random walk follows a sudden change (a square-wave edge, a joint
that sticks) only over many samples. A fast random walk follows edges but passes the encoder
noise through. This filter keeps the slow one and adds a generalized likelihood ratio (GLR) test
for an abrupt change ν in d (Willsky & Jones, 1976): for every candidate change time j in the
last ``window`` samples it propagates the change's signature through the filter,

    Φ_k = F_k Φ_{k−1} (Φ_j = F_j E),     J⁻_k = F_k J_{k−1},     ρ_k = H (Φ_k − J⁻_k),
    J_k = J⁻_k + K_k ρ_k,                b_j += ρ_kᵀ S_k⁻¹ r_k,   C_j += ρ_kᵀ S_k⁻¹ ρ_k,

(r_k, S_k, K_k the innovation, its covariance and the gain; E picks d) and the log-likelihood
ratio ℓ_j = b_jᵀ C_j⁻¹ b_j. Only the difference D = Φ − J enters (ρ_k = H F_k D_{k−1}), so the
filter keeps D alone: D_k = (I − K_k H) F_k D_{k−1}, D_{j−1} = E (half the propagation of Φ and J
apart). When max_j ℓ_j exceeds the χ²(3) threshold of the false-alarm
probability ``alpha`` per sample, the change is estimated ν̂ = C⁻¹ b, the state corrected with
everything learnt since j, z += D ν̂, its covariance widened by D C⁻¹ Dᵀ, and
the candidates restarted. So the filter averages as long as the data allow and re-estimates
from the samples after a change as soon as they show one.

Two models of the user's input and a brake-aware variant, each with one noise rule for every
scenario and resolution (R scales with the encoder, nothing else does):

* ``jkf`` (:meth:`JumpKF.steady`, ``order=1, space="task"``): the state is the hand FORCE F
  (τ_in = J⁻ᵀ F), a random walk with density (2π f_u F_u)², f_u = 5 Hz, F_u = 0.3 mN: the filter
  averages over hundreds of samples while the hand holds its force — a constant force stays
  constant as the pose, and with it J, changes — and leaves every change to the GLR: for
  piecewise-steady forces (square waves, holding);
* ``jkf_rate`` (:meth:`JumpKF.tracking`, ``order=2, space="joint"``): the state is the joint
  torque d and its rate ḋ, ḋ a random walk with density w³ (w τ_u)², w = 2π f_u, f_u = 5 Hz,
  τ_u = 1 mN·m — the torque's rate may change by w² τ_u within 1/w: for smoothly varying forces
  (the paper's 3.5 Hz inputs);
* ``jkf_brake`` (:meth:`JumpKF.brake_aware`): ``jkf_rate`` with the brakes in the model. The
  others are told the signed torque the host expects (−u·sign θ̇ from the rate estimate), which is
  wrong whenever the joint reverses or creeps inside the rate's uncertainty. This one is told the
  magnitudes u and, with the Gaussian belief θ̇_i ~ N(m, σ²) of its own state, predicts with the
  expected torque E[−u sign θ̇] = −u erf(m / (√2 σ)) and puts its variance u² (1 − erf²) into the
  process noise of θ̈ over the step: where the sign is in doubt the filter trusts the model less
  and does not push the brake's error into the user torque. A doubt that lasts is a held joint,
  whose torque is not white noise but a persistent unknown: where the variance exceeds half of u²
  (``held``), ``StillJointGuard`` takes the joint as it takes still ones (no brake torque fed, the
  output extrapolated and clipped to what the hold allows). For controllers that hold and release
  joints (S4, S6). It also tells the controller which joints' direction it is not sure of
  (``sign_doubt``: |E[sign θ̇]| < ``SURE_SIGN`` = 0.9999, i.e. |m| < 3.9 σ), and the controller
  releases those brakes: a brake engaged on a joint of doubtful direction either holds it (the
  user's torque unobservable) or acts with a sign the filter can only guess. With the baseline
  controller it chattered there, engaging and releasing every other sample as the rate estimate
  crossed zero. SURE_SIGN: by the mean of S4's and S6's errors relative to the paper at 12, 14 and
  16 bits, 0.95 … 0.99999 gave 0.498, 0.455, 0.432, 0.429, 0.406 (0.620 without the release);
  stricter values keep buying estimation with rendering (tools/report/rendering.py, S4 at 14 bits: the
  gap to the best displayable force 17.9 % without, 19.0 % at 0.9999, 21.0 % at 1 − 10⁻¹²) and
  0.9999 is the knee of that trade. jkf's S3 and S5 were worse with it (S3 2.86° / 2.01 % →
  3.01° / 2.65 % at 0.99), so the other rules do not ask. Its own rule: τ_u = 3 mN·m and
  a_m = 50 rad/s² — a filter whose brakes stick, slip and reverse has to let its rate and its
  torque move faster than in free motion. Chosen once on a 3×3 grid (τ_u 2–4 mN·m × a_m 30–50
  rad/s²) by the mean of S4's and S6's errors relative to the paper at 12, 14 and 16 bits (a_m =
  100 beyond it was worse at 14 bits: S4 4.85° / 6.57 %, S6 6.85° / 7.57 %). The whole grid is
  within 3 % of that mean, and all 54 of its
  runs beat jkf_rate's rule on magnitude, 52 on direction too (12 bits S4: 8.31° / 13.98 % →
  5.89° / 8.67 %). The faster rule is worse for steady forces (S1, S3, S5: jkf's) and for free
  motion (S2: jkf_rate's);
* all: R = LSB²/12 per joint (uniform quantisation, LSB = 2π / 2^bits), rate process noise
  (a_m dt)² with a_m = 10 rad/s² (one-step model mismatch) unless said otherwise, alpha = 1e-4
  (one false alarm per 10 s at 1 kHz; a false alarm moves the estimate by about its own 4σ),
  window 12 samples (the detection delay seen at 12 bits is ≤ 4 samples).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.stats import chi2

from . import mat3
from ._jit import njit
from .dynamics import JointTerms


def _vec(v) -> tuple[float, float, float]:
    """Three floats (the kernel is compiled for float tuples; an int or a numpy scalar would not do)."""
    return (float(v[0]), float(v[1]), float(v[2]))


def _mat(A) -> tuple:
    return tuple(map(float, A))


class JumpKFState(NamedTuple):
    z: np.ndarray  # (9,) [θ (rad), θ̇ (rad/s), d (N·m)]
    P: np.ndarray  # (9, 9)
    D: np.ndarray  # (L, 9, 3) per candidate, the change's signature on the state less the
    #: filter's response to it so far (Φ − J, module docstring)
    b: np.ndarray  # (L, 3)
    C: np.ndarray  # (L, 3, 3)
    age: np.ndarray  # (L,) samples since the candidate's change time; −1: unused
    jumps: int  # changes detected so far


@njit
def brake_torque_belief(u: float, m: float, p: float) -> tuple:
    """Mean and variance of a sliding brake's torque −|u|·sign(θ̇) when θ̇ ~ N(m, p)."""
    e = math.erf(m / math.sqrt(2.0 * max(p, 1e-30)))
    return -abs(u) * e, u * u * (1.0 - e * e)


@njit
def _doubtful(z, P, sure: float) -> tuple:
    """Per joint: |E[sign θ̇]| = |erf(m / (√2 σ))| < ``sure`` under the belief θ̇ ~ N(m, σ²)."""
    s2 = math.sqrt(2.0)
    return (abs(math.erf(z[3] / (s2 * math.sqrt(max(P[3, 3], 1e-30))))) < sure,
            abs(math.erf(z[4] / (s2 * math.sqrt(max(P[4, 4], 1e-30))))) < sure,
            abs(math.erf(z[5] / (s2 * math.sqrt(max(P[5, 5], 1e-30))))) < sure)


@njit
def _t9(A) -> tuple:
    """A 3×3 array as mat3's flat row-major tuple."""
    return (A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2], A[2, 0], A[2, 1], A[2, 2])


@njit
def _inv3(A):
    """Inverse of a 3×3 array by mat3's adjugate (a LAPACK call costs more than the arithmetic)."""
    return np.array(mat3.inv(_t9(A))).reshape(3, 3)


@njit
def _mv3(A, v) -> tuple:
    """A v for a 3×3 array and a 3-vector, by mat3 on tuples: numba's ``@`` calls BLAS, whose call
    costs ~0.4 µs against ~0.05 µs of arithmetic at this size."""
    return mat3.matvec(_t9(A), (v[0], v[1], v[2]))


@njit
def _quad3(C, v) -> float:
    """vᵀ C⁻¹ v for a 3×3 C, without array temporaries."""
    w = (v[0], v[1], v[2])
    return mat3.dot(w, mat3.matvec(mat3.inv(_t9(C)), w))


@njit
def _correct(z, P, Dm, b, C, s):
    """The GLR correction of candidate ``s``: ν̂ = C⁻¹b, z + D ν̂, P + D C⁻¹ Dᵀ."""
    Ci = _inv3(C[s])
    D = Dm[s]
    return z + D @ (Ci @ b[s]), P + D @ Ci @ D.T


@njit
def _sparse_rows(F):
    """Per row of F, its non-zero columns (ascending) and their count: the transition is the
    identity plus a few dt terms, so products with it skip the zeros."""
    n = F.shape[0]
    nz = np.zeros((n, n), dtype=np.int64)
    cnt = np.zeros(n, dtype=np.int64)
    for i in range(n):
        for m in range(n):
            if F[i, m] != 0.0:
                nz[i, cnt[i]] = m
                cnt[i] += 1
    return nz, cnt


@njit
def _sandwich(F, P, nz, cnt):
    """F P Fᵀ for a sparse F (``_sparse_rows``), symmetric."""
    n = F.shape[0]
    FP = np.empty((n, n))
    for i in range(n):
        for k in range(n):
            acc = 0.0
            for c in range(cnt[i]):
                m = nz[i, c]
                acc += F[i, m] * P[m, k]
            FP[i, k] = acc
    out = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for c in range(cnt[j]):
                m = nz[j, c]
                acc += FP[i, m] * F[j, m]
            out[i, j] = acc
            out[j, i] = acc
    return out


@njit
def _joseph_into(Pp, K, S, out):
    """(I − K H) Pp (I − K H)ᵀ + K R Kᵀ with H = [I₃ 0] and S = H Pp Hᵀ + R, expanded:
    Pp − K Pp[:3] − (K Pp[:3])ᵀ + K S Kᵀ — symmetric, no n×n temporaries; written into ``out``."""
    n = Pp.shape[0]
    KS = np.empty((n, 3))
    for i in range(n):
        for j in range(3):
            KS[i, j] = K[i, 0] * S[0, j] + K[i, 1] * S[1, j] + K[i, 2] * S[2, j]
    for i in range(n):
        for j in range(i, n):
            acc = Pp[i, j]
            for m in range(3):
                acc += -K[i, m] * Pp[m, j] - Pp[i, m] * K[j, m] + KS[i, m] * K[j, m]
            out[i, j] = acc
            out[j, i] = acc


@njit
def _kernel(z, P, Dm, b, Cm, age, y, M, Jinv, task, Cqd, G, tau_a, cd, dt, Q, R, thresh, brakes):
    """One step (module docstring): the new (z, P, D, b, C, age), whether a change was corrected,
    the user torque, the innovation's log-likelihood, the largest GLR statistic, the innovation
    and its covariance (flat)."""
    zn = np.empty(z.shape[0])
    Pn = np.empty(P.shape)
    D2 = np.empty(Dm.shape)
    b2 = np.empty(b.shape)
    C2 = np.empty(Cm.shape)
    age2 = np.empty(age.shape, dtype=age.dtype)
    rest = _kernel_into(z, P, Dm, b, Cm, age, y, M, Jinv, task, Cqd, G, tau_a, cd, dt, Q, R, thresh,
                        brakes, zn, Pn, D2, b2, C2, age2)
    return (zn, Pn, D2, b2, C2, age2) + rest


@njit
def _kernel_into(z, P, Dm, b, Cm, age, y, M, Jinv, task, Cqd, G, tau_a, cd, dt, Q, R, thresh, brakes,
                 zn, Pn, D2, b2, C2, age2):
    """:func:`_kernel` writing the new state into the given arrays (the IMM's flat buffer: no
    allocation and copy of its own); returns the rest of ``_kernel``'s tuple."""
    n = z.shape[0]  # 9: d a random walk; 12: d, ḋ (ḋ a random walk)
    L = age.shape[0]
    Mi = np.array(mat3.inv(M)).reshape(3, 3)
    B = np.array(Jinv).reshape(3, 3).T.copy() if task else np.eye(3)
    tau_u = _mv3(B, z[6:9])  # the user's joint torque from the force state
    f = np.empty(3)
    var_b = np.zeros(3)
    for i in range(3):
        tb = tau_a[i]
        if brakes:  # tau_a holds magnitudes u: the torque −u·sign(θ̇) under this filter's belief
            tb, var_b[i] = brake_torque_belief(tau_a[i], z[3 + i], P[3 + i, 3 + i])
        f[i] = tb + tau_u[i] - Cqd[i] - G[i]
    a = _mv3(Mi, f)
    MB = np.array(mat3.matmul(_t9(Mi), _t9(B))).reshape(3, 3)  # (as _inv3: no BLAS call)
    zp = z.copy()
    for i in range(3):
        zp[i] = z[i] + dt * z[3 + i] + 0.5 * dt * dt * a[i]
        zp[3 + i] = z[3 + i] + dt * a[i]
        if n == 12:
            zp[6 + i] = z[6 + i] + dt * z[9 + i]
    F = np.eye(n)
    for i in range(3):
        F[i, 3 + i] = dt
        for j in range(3):
            F[i, 6 + j] = 0.5 * dt * dt * MB[i, j]
            F[3 + i, 6 + j] = dt * MB[i, j]
            F[3 + i, 3 + j] -= dt * Mi[i, j] * cd
        if n == 12:
            F[6 + i, 9 + i] = dt
    nz, cnt = _sparse_rows(F)
    Pp = _sandwich(F, P, nz, cnt)
    Pp += Q
    if brakes:  # the brake torque's variance acts on θ̈ like process noise over the step
        Gm = np.zeros((6, 3))  # torque -> (θ, θ̇) over the step
        for i in range(3):
            for j in range(3):
                Gm[i, j] = 0.5 * dt * dt * Mi[i, j]
                Gm[3 + i, j] = dt * Mi[i, j]
        for i in range(6):
            for j in range(6):
                acc = 0.0
                for m in range(3):
                    acc += Gm[i, m] * var_b[m] * Gm[j, m]
                Pp[i, j] += acc
    S = Pp[0:3, 0:3] + R
    Si = _inv3(S)
    detS = mat3.det(_t9(S))
    K = np.empty((n, 3))
    for i in range(n):
        for j in range(3):
            K[i, j] = Pp[i, 0] * Si[0, j] + Pp[i, 1] * Si[1, j] + Pp[i, 2] * Si[2, j]
    r = np.empty(3)
    for i in range(3):
        r[i] = y[i] - zp[i]
    for i in range(n):  # (K r summed first: the rounding of zp + K r)
        zn[i] = zp[i] + (K[i, 0] * r[0] + K[i, 1] * r[1] + K[i, 2] * r[2])
    _joseph_into(Pp, K, S, Pn)
    # GLR bank: age the candidates, the oldest slot takes the new change time (j = this step).
    # Explicit loops, no temporaries: L candidates × (n×n×3) products per cycle.
    D2[...] = 0.0
    b2[...] = b
    C2[...] = Cm
    age2[...] = age
    slot, oldest = 0, -1  # the first unused slot, else the oldest candidate's
    for s in range(L):
        if age2[s] < 0:
            slot = s
            break
        if age2[s] > oldest:
            slot, oldest = s, age2[s]
    Sir = _mv3(Si, r)
    rho = np.empty((3, 3))
    SiR = np.empty((3, 3))
    best, best_s = 0.0, -1
    for s in range(L):
        FD = D2[s]  # F D for now (the new candidate: F E, E picking d)
        if s == slot:
            for i in range(n):
                for j in range(3):
                    FD[i, j] = F[i, 6 + j]
            b2[s, :] = 0.0
            C2[s, :, :] = 0.0
            age2[s] = 0
        elif age2[s] >= 0:
            Ds = Dm[s]
            for i in range(n):
                p0 = p1 = p2 = 0.0
                for c in range(cnt[i]):  # F's non-zeros, in column order
                    m = nz[i, c]
                    f_im = F[i, m]
                    p0 += f_im * Ds[m, 0]
                    p1 += f_im * Ds[m, 1]
                    p2 += f_im * Ds[m, 2]
                FD[i, 0] = p0
                FD[i, 1] = p1
                FD[i, 2] = p2
            age2[s] += 1
        else:
            continue
        for i in range(3):  # ρ = H F D
            for j in range(3):
                rho[i, j] = FD[i, j]
        for i in range(n):  # D = F D − K ρ
            for j in range(3):
                acc = 0.0
                for m in range(3):
                    acc += K[i, m] * rho[m, j]
                FD[i, j] -= acc
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for m in range(3):
                    acc += Si[i, m] * rho[m, j]
                SiR[i, j] = acc
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += rho[m, j] * Sir[m]
            b2[s, j] += acc
            for jj in range(3):
                acc = 0.0
                for m in range(3):
                    acc += rho[m, j] * SiR[m, jj]
                C2[s, j, jj] += acc
        ell = _quad3(C2[s], b2[s])
        if ell > best:
            best, best_s = ell, s
    jumped = False
    if best > thresh:
        zc, Pc = _correct(zn, Pn, D2, b2, C2, best_s)
        zn[...] = zc
        Pn[...] = Pc
        age2[:] = -1
        jumped = True
    tau = _mv3(B, zn[6:9])
    # log N(r; 0, S) of this sample's innovation (before any correction) and the largest GLR
    # statistic (2 log of the likelihood ratio of a change): the mode likelihood of an
    # interacting-multiple-model bank (estimator.imm)
    loglik = -0.5 * (r[0] * Sir[0] + r[1] * Sir[1] + r[2] * Sir[2] + math.log(detS)
                     + 3.0 * math.log(2.0 * math.pi))
    return (jumped, (tau[0], tau[1], tau[2]), loglik, best,
            (r[0], r[1], r[2]), _t9(S))


#: jkf_brake: a joint counts as held when its brake torque's variance exceeds this fraction of u²
#: (sign belief |E| < 1/√2: more doubtful than sure)
HOLD_VARIANCE = 0.5
_HOLD_SIGN = math.sqrt(1.0 - HOLD_VARIANCE)
#: jkf_brake: the controller may brake a joint only where this filter is sure of its direction,
#: |E[sign θ̇]| = |erf(m / (√2 σ))| ≥ SURE_SIGN (|m| ≥ 3.9 σ); elsewhere the brake is released
SURE_SIGN = 0.9999
#: the rules' input scales: F_u [N] of jkf (task-space force), τ_u [N·m] of jkf_rate and jkf_brake
#: (joint torque)
STEADY_SCALE = 3e-4
TRACKING_SCALE = 1e-3
BRAKE_SCALE = 3e-3
#: a_m [rad/s²]: the rate's white acceleration noise (one-step model mismatch); jkf_brake's own
MODEL_ACCEL = 10.0
BRAKE_ACCEL = 50.0


class JumpKF:
    """Joint angle, rate and user torque from encoder angles, with change detection (module docstring)."""

    brakes_in_model = False  # the kernel's flag: tau_a is signed torque (BrakeAwareJumpKF: magnitudes)

    def __init__(self, c_d: float, dt: float = 1e-3, bits: int = 14, f_u: float = 5.0,
                 tau_u: float = 3e-5, a_m: float = MODEL_ACCEL, alpha: float = 1e-4, window: int = 12,
                 order: int = 1, space: str = "task") -> None:
        if space not in ("task", "joint"):
            raise ValueError(f"JumpKF: space must be 'task' or 'joint', got {space!r}")
        self.space = space
        self._task = space == "task"  # the kernel's flag, looked up once
        if not (dt > 0 and bits > 0 and f_u > 0 and tau_u > 0 and a_m >= 0 and 0 < alpha < 1
                and window >= 1 and order in (1, 2)):
            raise ValueError("JumpKF: dt, bits, f_u, tau_u must be > 0, a_m ≥ 0, 0 < alpha < 1, "
                             "window ≥ 1, order 1 or 2")
        self.c_d = float(c_d)
        self.dt = float(dt)
        self.bits = int(bits)
        lsb = 2.0 * math.pi / 2.0**bits
        self.R = np.eye(3) * lsb * lsb / 12.0
        self.q_d = (2.0 * math.pi * f_u * tau_u) ** 2  # order 1 only
        self.n = n = 6 + 3 * order
        w = 2.0 * math.pi * f_u
        Q = np.zeros((n, n))
        Q[3:6, 3:6] = np.eye(3) * (a_m * dt) ** 2
        if order == 1:
            Q[6:9, 6:9] = np.eye(3) * self.q_d * dt
        else:  # ḋ a random walk: the torque's rate changes by w² τ_u within 1/w
            qr = w**3 * (w * tau_u) ** 2
            Q[6:9, 6:9] = np.eye(3) * qr * dt**3 / 3.0
            Q[6:9, 9:12] = Q[9:12, 6:9] = np.eye(3) * qr * dt**2 / 2.0
            Q[9:12, 9:12] = np.eye(3) * qr * dt
        self.Q = Q
        self.window = int(window)
        self.threshold = float(chi2.isf(alpha, 3))
        self.order = int(order)
        self.name = "jkf" if order == 1 else "jkf_rate"
        self.gain = tau_u  # the rule's torque scale, reported as the estimator's tuning knob

    @classmethod
    def steady(cls, c_d: float, bits: int, dt: float = 1e-3) -> JumpKF:
        """``jkf``: random-walk torque, for piecewise-steady forces (module docstring)."""
        return cls(c_d, dt, bits, tau_u=STEADY_SCALE, order=1, space="task")

    @classmethod
    def tracking(cls, c_d: float, bits: int, dt: float = 1e-3) -> JumpKF:
        """``jkf_rate``: torque and its rate, for smoothly varying forces (module docstring)."""
        return cls(c_d, dt, bits, tau_u=TRACKING_SCALE, order=2, space="joint")

    @classmethod
    def brake_aware(cls, c_d: float, bits: int, dt: float = 1e-3) -> BrakeAwareJumpKF:
        """``jkf_brake``: ``jkf_rate``'s model with the brakes' sign uncertainty in it, and its own
        noise rule (module docstring)."""
        return BrakeAwareJumpKF(c_d, dt, bits, tau_u=BRAKE_SCALE, a_m=BRAKE_ACCEL, order=2, space="joint")

    def init(self, terms: JointTerms) -> JumpKFState:
        n = self.n
        z = np.zeros(n)
        z[0:3] = terms.theta
        # prior: at rest, |τ_in| ≲ 0.05 N·m, i.e. |F| ≲ 2 N on the ~25 mm lever of the home pose
        p_in = 2.0**2 if self.space == "task" else 0.05**2
        P = np.diag([self.R[0, 0]] * 3 + [1.0] * 3 + [p_in] * 3 + [1.0] * (n - 9))
        L = self.window
        return JumpKFState(z, P, np.zeros((L, n, 3)), np.zeros((L, 3)),
                           np.zeros((L, 3, 3)), -np.ones(L, dtype=np.int64), 0)

    def step(self, state: JumpKFState, terms: JointTerms, tau_a: mat3.Vec3, dt: float
             ) -> tuple[JumpKFState, mat3.Vec3]:
        z, P, D, b, C, age, jumped, tau, _, _, _, _ = _kernel(
            state.z, state.P, state.D, state.b, state.C, state.age,
            _vec(terms.theta), _mat(terms.M), _mat(terms.Jinv), self._task, _vec(terms.Cqd),
            _vec(terms.G), _vec(tau_a), self.c_d, dt, self.Q, self.R, self.threshold,
            self.brakes_in_model)
        return JumpKFState(z, P, D, b, C, age, state.jumps + int(jumped)), tau

    @staticmethod
    def rate(state: JumpKFState) -> mat3.Vec3:
        z = state.z
        return (float(z[3]), float(z[4]), float(z[5]))


class BrakeAwareJumpKF(JumpKF):
    """``jkf_brake``: told the brakes' torque MAGNITUDES, it signs them itself under its own rate
    belief, says which joints it takes as held and which joints' direction it doubts (module
    docstring; ``estimator.observers.BrakeAwareEstimator`` and ``DirectionDoubt``)."""

    brakes_in_model = True

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.name = "jkf_brake"

    def held(self, state: JumpKFState, tau_a: mat3.Vec3) -> tuple[bool, bool, bool]:
        """Joints to treat as held still by their brake: where this
        filter's sign belief is more doubtful than sure, the brake torque's variance above
        ``HOLD_VARIANCE`` · u² (StillJointGuard then handles them, as it does still joints). That
        variance is u²(1 − E²), E = E[sign θ̇], so it is the direction test at |E| < √(1 − HOLD_VARIANCE)."""
        d = _doubtful(state.z, state.P, _HOLD_SIGN)
        return (d[0] and tau_a[0] != 0.0, d[1] and tau_a[1] != 0.0, d[2] and tau_a[2] != 0.0)

    def sign_doubt(self, state: JumpKFState) -> tuple[bool, bool, bool]:
        """Joints whose direction this filter is not sure of, |E[sign θ̇]| < ``SURE_SIGN``, for the
        controller to release (module docstring)."""
        return _doubtful(state.z, state.P, SURE_SIGN)


#: the fixed rules by name: (c_d, bits, dt) -> JumpKF, for the daemon config, the offline runner,
#: the benchmarks and the warm-up
RULES = {"jkf": JumpKF.steady, "jkf_rate": JumpKF.tracking, "jkf_brake": JumpKF.brake_aware}
