"""``auto``: an Interacting Multiple Model filter over the jump-detecting Kalman rules.

The three fixed rules of ``estimator.jump_kf`` are each best somewhere (``jkf`` on steady forces,
``jkf_rate`` on smoothly varying ones, ``jkf_brake`` where brakes hold and release joints) and no
one knows beforehand which applies. ``auto`` runs them as the modes of an IMM filter (Blom &
Bar-Shalom, "The interacting multiple model algorithm for systems with Markovian switching
coefficients", IEEE TAC 33(8), 1988; Bar-Shalom, Li & Kirubarajan, *Estimation with Applications
to Tracking and Navigation*, Wiley 2001, ch. 11.6): the mode sequence is a Markov chain with
transition matrix Π (Π[i, j] = P(mode j at k | mode i at k−1), filterpy's convention). Per sample:

1. interaction: c̄_j = Σ_i Π_ij μ_i, ω_ij = Π_ij μ_i / c̄_j, and each mode starts from the mixture
   x0_j = Σ_i ω_ij x_i, P0_j = Σ_i ω_ij [P_i + (x_i − x0_j)(x_i − x0_j)ᵀ];
2. mode-matched filtering: each mode's own step (``jump_kf._kernel``: predict, update, and its own
   GLR jump detector and correction, which are not mixed) from (x0_j, P0_j), with the Gaussian
   likelihood Λ_j = N(r_j; 0, S_j) of its innovation;
3. mode probabilities μ_j ∝ c̄_j Λ_j^γ (γ = 1 is the textbook filter; γ < 1 tempers it, see the
   study);
4. combination: the output torque τ̂ = Σ μ_j τ_j and its covariance Σ μ_j [P_τ,j + (τ_j − τ̂)(·)ᵀ],
   the rate θ̇ = Σ μ_j θ̇_j.

The modes' states differ: ``jkf``'s is [θ, θ̇, F] with F the hand force in task space, the others'
[θ, θ̇, τ, τ̇] in joint space. They are mixed in the target mode's own coordinates through the
linear map of the current pose, τ = J⁻ᵀ F (and F = Jᵀ τ back); a mode without τ̇ contributes τ̇ = 0
with no variance (its random-walk model has no rate; "zero augmentation").

Brake input: ``auto`` is told the brakes' torque magnitudes u (``brakes_in_model``, as
``jkf_brake``). ``jkf_brake`` takes them as they are; ``jkf`` and ``jkf_rate`` get the torque the
host would expect, −u·sign(θ̇) from the previous combined rate where |θ̇| > ``STILL_EPS`` and 0 on a
still joint (which the still-joint guard takes anyway). Held joints (``held``) and the joints
whose brakes the controller should release (``sign_doubt``) follow ``jkf_brake`` only while its
mode is in charge (probability ≥ ``gate``): elsewhere a joint is held when it is still under a
brake, as for the other rules, and nothing is released. Other rules (``IMMConfig.held_rule``,
``release_rule``) take jkf_brake's belief always, the mixture's, or both (a joint counts only where
both doubt its direction: :data:`AUTO_CONFIG`).

With one mode ``auto`` is exactly that rule (tests). The configuration chosen is
:data:`AUTO_CONFIG` (docs/auto-estimator-study.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import mat3
from ._jit import njit
from .dynamics import JointTerms
from .force_approx import STILL_EPS
from .jump_kf import _HOLD_SIGN, RULES, SURE_SIGN, JumpKF, _kernel_into

_RULE_CODES = {"gated": 0, "brake": 1, "mixture": 2, "both": 3}


@dataclass(frozen=True)
class IMMConfig:
    """One fixed configuration of ``auto`` (every scenario, resolution, scene, brake state)."""

    modes: tuple[str, ...] = ("jkf", "jkf_rate", "jkf_brake")
    #: per mode, the probability of leaving it per sample (spread evenly over the other modes)
    leave: tuple[float, ...] = (1e-4, 1e-4, 1e-4)
    #: initial mode probabilities (None: uniform)
    mu0: tuple[float, ...] | None = None
    #: likelihood exponent γ (1: the textbook IMM)
    temper: float = 1.0
    #: floor on each mode probability after the update (0: none, the textbook IMM)
    floor: float = 0.0
    #: False: no interaction (each mode keeps its own state; a plain multiple-model bank)
    mix: bool = True
    #: the brake mode is "in charge" of held joints and releases at this probability or above
    gate: float = 0.5
    #: whose sign belief decides held joints / releases: "gated" (jkf_brake's while in charge, else
    #: the still test / no release), "brake" (jkf_brake's always), "mixture" (Σ μ_j E_j[sign θ̇]),
    #: "both" (jkf_brake's and the mixture's: a joint counts only where both doubt its direction)
    held_rule: str = "gated"
    release_rule: str = "gated"
    #: weight of a mode's GLR log-likelihood ratio ½(ℓ − threshold), added to its likelihood on the
    #: sample its detector corrects a change (0: the innovation likelihood only)
    glr_credit: float = 0.0
    #: at most this many nats of credit per correction (a model error, not a change, can make the
    #: statistic huge where the angles are nearly noise-free)
    glr_cap: float = math.inf
    #: "own": each mode's innovation likelihood N(r_j; 0, S_j); "common": every r_j judged by one
    #: covariance, the prior-weighted mean of the S_j (only the prediction errors decide)
    likelihood: str = "own"
    #: F_hat_std's calibration: the IMM's torque covariance times std_scale², plus (brake_sigma·u_i)²
    #: on every joint whose brake is on (the host's brake model is not exact: hysteresis, drag),
    #: plus u_i²/3 on a held joint
    std_scale: float = 1.0
    brake_sigma: float = 0.0

    def rule_code(self, which: str) -> int:
        v = getattr(self, which)
        if v not in _RULE_CODES:
            raise ValueError(f"IMMConfig: {which} must be one of {', '.join(_RULE_CODES)}, got {v!r}")
        return _RULE_CODES[v]

    def transition(self) -> np.ndarray:
        r = len(self.modes)
        if len(self.leave) != r:
            raise ValueError(f"IMMConfig: {r} modes need {r} leave probabilities, got {len(self.leave)}")
        Pi = np.eye(r)
        if r == 1:
            return Pi
        for i, p in enumerate(self.leave):
            if not 0.0 <= p < 1.0:
                raise ValueError(f"IMMConfig: leave probabilities must be in [0, 1), got {p}")
            Pi[i, :] = p / (r - 1)
            Pi[i, i] = 1.0 - p
        return Pi


#: the configuration chosen on the validation set (docs/auto-estimator-study.md): the textbook IMM
#: except that the modes' innovations are judged by one common covariance and tempered (γ = 0.5:
#: a force edge's few samples of innovation hand a light steady force to jkf_rate or jkf_brake less
#: often), jkf is left less readily than the others, and a joint is held or released only where
#: both jkf_brake and the mixture doubt its direction (jkf_brake alone released brakes the combined
#: estimate was sure of); F_hat_std calibrated on the same set (tools/tune/calib.py)
AUTO_CONFIG = IMMConfig(likelihood="common", held_rule="both", release_rule="both", temper=0.5,
                        leave=(1e-5, 1e-4, 1e-4), std_scale=0.9, brake_sigma=0.15)


class IMMState(NamedTuple):
    buf: np.ndarray  # every mode's z, P and GLR bank, then μ and the jump counts (flat)
    age: np.ndarray  # (r, L) the modes' GLR candidate ages
    tau: mat3.Vec3  # combined user-torque estimate [N·m]
    rate: mat3.Vec3  # combined joint-rate estimate [rad/s]
    cov: mat3.Mat3  # covariance of ``tau`` [(N·m)²], flat row-major
    held_pre: tuple[bool, bool, bool]  # the held test before "is a brake on" (see ``held``)
    by_belief: bool  # held_pre is the brake-aware sign-belief test (else the still test)
    doubt: tuple[bool, bool, bool] | None  # joints to release, None: none asked


# per-mode columns of the kernel's int table: offsets into the flat buffer (z, P, D, b, C, end),
# then the mode's order, task-space flag, brake flag and the offset of its Q in the Q buffer
_Z, _P, _D, _B, _C, _END, _ORDER, _TASK, _BRAKES, _QOFF = range(10)
META_COLS = _QOFF + 1
# the kernel's float table: temper, floor, gate, c_d, STILL_EPS, GLR credit and its cap, then
# thresholds (r), Π (r·r), R (9)
_F0 = 7


@njit
def _map_into(z, P, oi, ti, oj, tj, B, Bi, x, Pm):
    """Mode i's (z, P) in mode j's coordinates, written into x (nj) and Pm (nj × nj): θ, θ̇ as they
    are, the input block through G = J⁻ᵀ (task → joint), Jᵀ (joint → task) or I, a missing rate
    block zero (zero augmentation), an extra one dropped."""
    ni = 6 + 3 * oi
    nj = 6 + 3 * oj
    G = np.eye(3) if ti == tj else (B if ti else Bi)
    keep = oi == 2 and oj == 2
    TP = np.zeros((nj, ni))  # T P, T = blockdiag(I₆, G, G | 0)
    for a in range(nj):
        if a < 6:
            for c in range(ni):
                TP[a, c] = P[a, c]
        elif a < 9 or keep:
            base = 6 if a < 9 else 9
            for c in range(ni):
                TP[a, c] = (G[a - base, 0] * P[base, c] + G[a - base, 1] * P[base + 1, c]
                            + G[a - base, 2] * P[base + 2, c])
    for a in range(nj):
        if a < 6:
            x[a] = z[a]
        elif a < 9 or keep:
            base = 6 if a < 9 else 9
            x[a] = G[a - base, 0] * z[base] + G[a - base, 1] * z[base + 1] + G[a - base, 2] * z[base + 2]
        else:
            x[a] = 0.0
        for c in range(nj):  # (T P) Tᵀ, column by column
            if c < 6:
                Pm[a, c] = TP[a, c]
            elif c < 9 or keep:
                base = 6 if c < 9 else 9
                Pm[a, c] = (TP[a, base] * G[c - base, 0] + TP[a, base + 1] * G[c - base, 1]
                            + TP[a, base + 2] * G[c - base, 2])
            else:
                Pm[a, c] = 0.0


@njit
def _doubts(e_mix, e_brake, rule, sure):
    """Is the joint's direction in doubt, |E[sign θ̇]| < sure, by the rule's belief (IMMConfig)?"""
    if rule == 2:
        return abs(e_mix) < sure
    if rule == 3:
        return abs(e_mix) < sure and abs(e_brake) < sure
    return abs(e_brake) < sure


@njit
def _imm_kernel(buf, age, meta, fpar, Qbuf, flags, y, M, J, Jinv, Cqd, G, u, expected, have_expected,
                m_prev, dt):
    """One IMM cycle (module docstring): the new buffer and ages, then the combined torque, rate,
    torque covariance (flat), held test, its kind, whether to release and which joints."""
    out = np.empty(buf.shape[0])
    return (out,) + _imm_kernel_into(buf, age, meta, fpar, Qbuf, flags, y, M, J, Jinv, Cqd, G, u,
                                     expected, have_expected, m_prev, dt, out)


@njit
def _imm_kernel_into(buf, age, meta, fpar, Qbuf, flags, y, M, J, Jinv, Cqd, G, u, expected,
                     have_expected, m_prev, dt, out):
    """:func:`_imm_kernel` writing the new buffer into ``out`` (the compiled cycle's state array:
    no copy of its own); returns the rest of its tuple."""
    r = meta.shape[0]
    L = age.shape[1]
    mix, held_rule, release_rule, common = flags
    temper, floor, gate, cd, eps, credit = fpar[0], fpar[1], fpar[2], fpar[3], fpar[4], fpar[5]
    credit_cap = fpar[6]
    R = fpar[_F0 + r + r * r:_F0 + r + r * r + 9].reshape((3, 3))
    g0 = meta[r - 1, _END]
    age2 = np.empty_like(age)
    mu = buf[g0:g0 + r]
    B = np.empty((3, 3))  # J⁻ᵀ: task force -> joint torque
    Bi = np.empty((3, 3))  # Jᵀ: joint torque -> task force
    for a in range(3):
        for c in range(3):
            B[a, c] = Jinv[3 * c + a]
            Bi[a, c] = J[3 * c + a]
    # 1. interaction: c̄_j = Σ_i Π_ij μ_i
    cbar = np.zeros(r)
    for j in range(r):
        for i in range(r):
            cbar[j] += fpar[_F0 + r + i * r + j] * mu[i]
    # the modes without the brakes in them get the torque the host expects: ControlStep's (as it
    # would tell them alone), else −u·sign(θ̇) of the previous combined rate, 0 where still
    if have_expected:
        signed = expected
    else:
        s = [0.0, 0.0, 0.0]
        for a in range(3):
            if abs(m_prev[a]) > eps:
                s[a] = -u[a] if m_prev[a] > 0.0 else u[a]
        signed = (s[0], s[1], s[2])
    ll = np.zeros(r)
    cred = np.zeros(r)
    res = np.zeros((r, 3))  # each mode's innovation and its covariance (flat)
    Sall = np.zeros((r, 9))
    taus = np.zeros((r, 3))
    rates = np.zeros((r, 3))
    Ptau = np.zeros((r, 3, 3))
    E_all = np.zeros((r, 3))  # each mode's E[sign θ̇] under its own posterior
    xs = np.zeros((r, 12))
    Ps = np.zeros((r, 12, 12))
    kb = -1
    s2 = math.sqrt(2.0)
    for j in range(r):
        mj = meta[j]
        oj, tj = mj[_ORDER], mj[_TASK] != 0
        nj = 6 + 3 * oj
        if mix and r > 1 and cbar[j] > 0.0:
            x0 = np.zeros(nj)
            P0 = np.zeros((nj, nj))
            for i in range(r):
                mi = meta[i]
                oi, ti = mi[_ORDER], mi[_TASK] != 0
                ni = 6 + 3 * oi
                zi = buf[mi[_Z]:mi[_Z] + ni]
                Pi_ = buf[mi[_P]:mi[_P] + ni * ni].reshape((ni, ni))
                if oi == oj and ti == tj:
                    xs[i, :nj] = zi
                    Ps[i, :nj, :nj] = Pi_
                else:
                    _map_into(zi, Pi_, oi, ti, oj, tj, B, Bi, xs[i], Ps[i])
                w = fpar[_F0 + r + i * r + j] * mu[i] / cbar[j]
                for a in range(nj):
                    x0[a] += w * xs[i, a]
            for i in range(r):
                w = fpar[_F0 + r + i * r + j] * mu[i] / cbar[j]
                if w == 0.0:
                    continue
                for a in range(nj):
                    da = xs[i, a] - x0[a]
                    for c in range(nj):
                        P0[a, c] += w * (Ps[i, a, c] + da * (xs[i, c] - x0[c]))
        else:
            x0 = buf[mj[_Z]:mj[_Z] + nj].copy()
            P0 = buf[mj[_P]:mj[_P] + nj * nj].reshape((nj, nj)).copy()
        Dm = buf[mj[_D]:mj[_D] + L * nj * 3].reshape((L, nj, 3))
        bb = buf[mj[_B]:mj[_B] + L * 3].reshape((L, 3))
        Cm = buf[mj[_C]:mj[_C] + L * 9].reshape((L, 3, 3))
        Q = Qbuf[mj[_QOFF]:mj[_QOFF] + nj * nj].reshape((nj, nj))
        brk = mj[_BRAKES] != 0
        # 2. mode-matched filtering: the rule's own step (and GLR) from the mixed prior
        # the rule's new state straight into this cycle's buffer
        zn = out[mj[_Z]:mj[_Z] + nj]
        Pn = out[mj[_P]:mj[_P] + nj * nj].reshape((nj, nj))
        jumped, tj_, lj, glr, rj, Sj = _kernel_into(
            x0, P0, Dm, bb, Cm, age[j], y, M, Jinv, tj, Cqd, G, u if brk else signed, cd, dt,
            Q, R, fpar[_F0 + j], brk, zn, Pn, out[mj[_D]:mj[_D] + L * nj * 3].reshape((L, nj, 3)),
            out[mj[_B]:mj[_B] + L * 3].reshape((L, 3)), out[mj[_C]:mj[_C] + L * 9].reshape((L, 3, 3)),
            age2[j])
        out[g0 + r + j] = buf[g0 + r + j] + (1.0 if jumped else 0.0)
        ll[j] = lj
        gcred = 0.0
        for a in range(3):
            res[j, a] = rj[a]
        for a in range(9):
            Sall[j, a] = Sj[a]
        if jumped:  # the data since the change, better explained by the corrected model: credit
            # the mode its GLR log-likelihood ratio ½ℓ beyond the test's threshold
            gcred = min(credit * 0.5 * (glr - fpar[_F0 + j]), credit_cap)
        ll[j] += gcred
        cred[j] = gcred
        for a in range(3):
            taus[j, a] = tj_[a]
            rates[j, a] = zn[3 + a]
            E_all[j, a] = math.erf(zn[3 + a] / (s2 * math.sqrt(max(Pn[3 + a, 3 + a], 1e-30))))
        for a in range(3):  # the mode's torque covariance: G P_dd Gᵀ, G = J⁻ᵀ for a force state
            for c in range(3):
                if tj:
                    acc = 0.0
                    for p in range(3):
                        for q in range(3):
                            acc += B[a, p] * Pn[6 + p, 6 + q] * B[c, q]
                    Ptau[j, a, c] = acc
                else:
                    Ptau[j, a, c] = Pn[6 + a, 6 + c]
        if brk and kb < 0:
            kb = j
    if common:  # every mode's innovation judged by one covariance, the prior-weighted mean of theirs
        Sc = [0.0] * 9
        for j in range(r):
            for a in range(9):
                Sc[a] += cbar[j] * Sall[j, a]
        Sci = mat3.inv((Sc[0], Sc[1], Sc[2], Sc[3], Sc[4], Sc[5], Sc[6], Sc[7], Sc[8]))
        for j in range(r):
            v = (res[j, 0], res[j, 1], res[j, 2])
            q = mat3.dot(v, mat3.matvec(Sci, v))
            ll[j] = -0.5 * q + cred[j]
    # 3. mode probabilities: μ_j ∝ c̄_j Λ_j^γ (in logs: the likelihoods are far from 1)
    lw = np.empty(r)
    top = -np.inf
    for j in range(r):
        lw[j] = temper * ll[j] + (math.log(cbar[j]) if cbar[j] > 0.0 else -np.inf)
        top = max(top, lw[j])
    mun = np.empty(r)
    tot = 0.0
    for j in range(r):
        mun[j] = math.exp(lw[j] - top)
        tot += mun[j]
    for j in range(r):
        mun[j] /= tot
    if floor > 0.0:
        tot = 0.0
        for j in range(r):
            mun[j] = max(mun[j], floor)
            tot += mun[j]
        for j in range(r):
            mun[j] /= tot
    out[g0:g0 + r] = mun
    # 4. combination
    tau = np.zeros(3)
    rate = np.zeros(3)
    for j in range(r):
        for a in range(3):
            tau[a] += mun[j] * taus[j, a]
            rate[a] += mun[j] * rates[j, a]
    cov = np.zeros((3, 3))
    for j in range(r):
        for a in range(3):
            for c in range(3):
                cov[a, c] += mun[j] * (Ptau[j, a, c] + (taus[j, a] - tau[a]) * (taus[j, c] - tau[c]))
    # held joints and releases: jkf_brake's sign belief while its mode is in charge (or always, or
    # the mixture's Σ μ_j E_j); without a brake-aware mode, as jkf and jkf_rate: the still test and
    # no release
    E_mix = np.zeros(3)
    for j in range(r):
        for a in range(3):
            E_mix[a] += mun[j] * E_all[j, a]
    charge = kb >= 0 and mun[kb] >= gate
    hb = kb >= 0 and (held_rule != 0 or charge)
    release = kb >= 0 and (release_rule != 0 or charge)
    h = [False, False, False]
    dd = [False, False, False]
    for a in range(3):
        if hb:
            h[a] = _doubts(E_mix[a], E_all[kb, a], held_rule, _HOLD_SIGN)
        else:
            h[a] = abs(rate[a]) <= eps
        if release:
            dd[a] = _doubts(E_mix[a], E_all[kb, a], release_rule, SURE_SIGN)
    return (age2, (tau[0], tau[1], tau[2]), (rate[0], rate[1], rate[2]),
            (cov[0, 0], cov[0, 1], cov[0, 2], cov[1, 0], cov[1, 1], cov[1, 2], cov[2, 0], cov[2, 1],
             cov[2, 2]), (h[0], h[1], h[2]), hb, release, (dd[0], dd[1], dd[2]))


@njit
def _force_std(cov, J, h0, h1, h2, u0, u1, u2, scale, ks) -> tuple:
    """sqrt of diag(Jᵀ C J), C = scale² ``cov`` (flat 3×3) plus (ks u_i)² on each braked joint's
    diagonal and u_i²/3 on the held joints'."""
    s2 = scale * scale
    C = [s2 * cov[0], s2 * cov[1], s2 * cov[2], s2 * cov[3], s2 * cov[4], s2 * cov[5], s2 * cov[6],
         s2 * cov[7], s2 * cov[8]]
    k2 = ks * ks
    C[0] += u0 * u0 * (k2 + (1.0 / 3.0 if h0 else 0.0))
    C[4] += u1 * u1 * (k2 + (1.0 / 3.0 if h1 else 0.0))
    C[8] += u2 * u2 * (k2 + (1.0 / 3.0 if h2 else 0.0))
    out = [0.0, 0.0, 0.0]
    for j in range(3):
        acc = 0.0
        for i in range(3):
            for k in range(3):
                acc += J[3 * i + j] * C[3 * i + k] * J[3 * k + j]
        out[j] = math.sqrt(max(acc, 0.0))
    return (out[0], out[1], out[2])


class AutoIMM:
    """``auto``: the IMM filter over the jump-KF rules (module docstring)."""

    #: given the brakes' magnitudes (for jkf_brake) and the torques as the host expects them to
    #: act (for jkf and jkf_rate): ControlStep passes both, 6 floats
    brakes_in_model = True
    brake_input = "both"

    def __init__(self, c_d: float, bits: int, dt: float = 1e-3, config: IMMConfig = AUTO_CONFIG,
                 modes: tuple[JumpKF, ...] | None = None) -> None:
        self.config = config
        self.modes = modes if modes is not None else tuple(RULES[m](c_d, bits, dt) for m in config.modes)
        r = len(self.modes)
        if r < 1:
            raise ValueError("AutoIMM: at least one mode")
        if len(config.modes) != r:
            raise ValueError(f"AutoIMM: config names {len(config.modes)} modes, {r} given")
        windows = {m.window for m in self.modes}
        if len(windows) != 1:
            raise ValueError("AutoIMM: the modes' GLR windows must be equal")
        if not (config.temper > 0 and 0.0 <= config.floor < 1.0 / r and 0.0 <= config.gate <= 1.0):
            raise ValueError("AutoIMM: temper > 0, 0 ≤ floor < 1/r, 0 ≤ gate ≤ 1")
        self.L = windows.pop()
        self.c_d = float(c_d)
        self.dt = float(dt)
        self.bits = int(bits)
        self.R = self.modes[0].R
        self.name = "auto"
        self.gain = float(max(config.leave))  # the report's tuning column: the switching probability
        self.Pi = config.transition()
        meta, o, q = [], 0, 0
        for m in self.modes:
            n, L = m.n, self.L
            row = [o, o + n, o + n + n * n]  # z, P, D
            row.append(row[2] + L * n * 3)  # b
            row.append(row[3] + L * 3)  # C
            row.append(row[4] + L * 9)  # end
            o = row[-1]
            row += [m.order, int(m.space == "task"), int(m.brakes_in_model), q]
            q += n * n
            meta.append(row)
        self._meta = np.array(meta, dtype=np.int64)  # the kernel's int table (_Z … _QOFF)
        self.size = o + 2 * r  # then μ (r) and the jump counts (r)
        self._Q = np.concatenate([m.Q.ravel() for m in self.modes])
        self._fpar = np.concatenate([[config.temper, config.floor, config.gate, self.c_d, STILL_EPS,
                                      config.glr_credit, config.glr_cap],
                                     [m.threshold for m in self.modes], self.Pi.ravel(),
                                     self.R.ravel()]).astype(float)
        mu0 = np.full(r, 1.0 / r) if config.mu0 is None else np.asarray(config.mu0, float)
        if mu0.shape != (r,) or (mu0 < 0).any() or not mu0.sum() > 0:
            raise ValueError("AutoIMM: mu0 must be r non-negative numbers, not all zero")
        self.mu0 = mu0 / mu0.sum()
        if config.likelihood not in ("own", "common"):
            raise ValueError(f"IMMConfig: likelihood must be 'own' or 'common', got {config.likelihood!r}")
        self._flags = (int(config.mix), config.rule_code("held_rule"), config.rule_code("release_rule"),
                       int(config.likelihood == "common"))
        self._g0 = int(self._meta[-1, _END])
        self._kb = next((j for j, m in enumerate(self.modes) if m.brakes_in_model), -1)

    def init(self, terms: JointTerms) -> IMMState:
        buf = np.zeros(self.size)
        ages = np.empty((len(self.modes), self.L), dtype=np.int64)
        for j, m in enumerate(self.modes):
            st = m.init(terms)
            o = self._meta[j]
            buf[o[_Z]:o[_P]] = st.z
            buf[o[_P]:o[_D]] = st.P.ravel()
            buf[o[_D]:o[_B]] = st.D.ravel()
            buf[o[_B]:o[_C]] = st.b.ravel()
            buf[o[_C]:o[_END]] = st.C.ravel()
            ages[j] = st.age
        buf[self._g0:self._g0 + len(self.modes)] = self.mu0
        # at rest: every joint still (the first cycle's brakes are off anyway)
        return IMMState(buf, ages, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0,) * 9, (True, True, True),
                        False, None)

    def step(self, state: IMMState, terms: JointTerms, tau_a: mat3.Vec3, dt: float
             ) -> tuple[IMMState, mat3.Vec3]:
        # (ControlStep's terms are float tuples already: no conversion on this path)
        if len(tau_a) == 6:
            u, expected, have = tau_a[:3], tau_a[3:], True
        else:  # magnitudes only: the modes that need signs get them from the combined rate
            u, expected, have = tau_a, (0.0, 0.0, 0.0), False
        buf, age, tau, rate, cov, held, by_belief, release, doubt = _imm_kernel(
            state.buf, state.age, self._meta, self._fpar, self._Q, self._flags, terms.theta, terms.M,
            terms.J, terms.Jinv, terms.Cqd, terms.G, u, expected, have, state.rate, dt)
        return IMMState(buf, age, tau, rate, cov, held, by_belief, doubt if release else None), tau

    @staticmethod
    def rate(state: IMMState) -> mat3.Vec3:
        return state.rate

    def held(self, state: IMMState, tau_a: tuple) -> tuple[bool, bool, bool]:
        """Joints to treat as held still by their brake: ``jkf_brake``'s sign-belief test (module
        docstring) where a brake is on (u ≠ 0); else, as the guard does for jkf and jkf_rate, still
        (|θ̇| ≤ STILL_EPS) where the host expects a brake torque."""
        h = state.held_pre
        k = 3 if (len(tau_a) == 6 and not state.by_belief) else 0
        return (h[0] and tau_a[k] != 0.0, h[1] and tau_a[k + 1] != 0.0, h[2] and tau_a[k + 2] != 0.0)

    @staticmethod
    def torque_cov(state: IMMState) -> np.ndarray:
        """Covariance of the combined user-torque estimate [(N·m)²], 3×3."""
        return np.array(state.cov).reshape(3, 3)

    def force_std(self, state: IMMState, J: mat3.Mat3, held: tuple | None = None,
                  tau_a: tuple | None = None) -> mat3.Vec3:
        """Standard deviation of each component of F̂ = Jᵀ τ̂ [N]: Cov(F̂) = Jᵀ Cov(τ̂) J, ``J`` the
        pose's Jacobian (θ̇ = J ẋ, flat). A joint the still-joint guard took as held (``held``, with
        the brake magnitudes ``tau_a``) reports the guard's extrapolation, which the data do not
        check: its variance gets that of a torque anywhere in the hold's interval ±u, u²/3. The
        configuration's ``std_scale`` and ``brake_sigma`` calibrate it (IMMConfig)."""
        c = self.config
        if tau_a is None:
            return _force_std(state.cov, J, False, False, False, 0.0, 0.0, 0.0, c.std_scale, 0.0)
        h = held if held is not None else (False, False, False)
        return _force_std(state.cov, J, h[0], h[1], h[2], abs(tau_a[0]), abs(tau_a[1]), abs(tau_a[2]),
                          c.std_scale, c.brake_sigma)

    @staticmethod
    def sign_doubt(state: IMMState) -> tuple[bool, bool, bool] | None:
        """Joints whose brakes the controller should release (``jkf_brake``'s ``sign_doubt``, only
        while its mode is in charge; else None)."""
        return state.doubt

    def probabilities(self, state: IMMState) -> np.ndarray:
        """The mode probabilities μ after the last sample, in ``config.modes`` order."""
        return state.buf[self._g0:self._g0 + len(self.modes)].copy()

    def jumps(self, state: IMMState) -> np.ndarray:
        """Changes each mode's GLR detector has corrected so far."""
        g0 = self._g0 + len(self.modes)
        return state.buf[g0:g0 + len(self.modes)].astype(np.int64)

    def mode_state(self, state: IMMState, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Mode j's posterior (z, P) in its own coordinates."""
        o, n = self._meta[j], self.modes[j].n
        return state.buf[o[_Z]:o[_P]].copy(), state.buf[o[_P]:o[_D]].reshape(n, n).copy()


def auto(c_d: float, bits: int, dt: float = 1e-3) -> AutoIMM:
    """``auto`` with its one fixed configuration (:data:`AUTO_CONFIG`)."""
    return AutoIMM(c_d, bits, dt, AUTO_CONFIG)


#: by name, as ``jump_kf.RULES``: (c_d, bits, dt) -> estimator
RULES_IMM = {"auto": auto}
