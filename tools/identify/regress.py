"""The lumped model's dynamic parameters by linear least squares (``haptics identify``).

The model (estimator/dynamics.py) is linear in its parameters:

    τ_user + τ_brake = M θ̈ + C θ̇ + G
                     = I_a θ̈ + m J⁻ᵀ(ẍ − g) + c_d θ̇ + k_arm γ(θ)

with M = I_a I + m J⁻ᵀJ⁻¹ and C θ̇ = c_d θ̇ + m J⁻ᵀ d/dt(J⁻¹) θ̇ (together m J⁻ᵀ ẍ, as ẍ = J⁻¹θ̈ +
d/dt(J⁻¹) θ̇), and G = G_arm − m J⁻ᵀ g with G_arm = k_arm γ(θ), γ the arm's gravity moment per unit
k_arm. So each sample gives three equations (one per joint) in (I_a, m, c_d[, k_arm]); the gravity
columns only with gravity on.

Signals (offline, so the filters need not be causal), per segment of consecutive samples:

1. the decoded angles through a zero-phase Butterworth low-pass ``PRE`` times above the fit's
   cutoff (the counts' noise goes, the motion stays); θ̇, θ̈ by central differences of them;
   x = FK(θ), ẋ = J⁻¹θ̇, ẍ = J⁻¹(θ̈ − J̇ẋ) (closed-form J̇ẋ); τ_user = J⁻ᵀ F with F the TRUTH frames';
2. the same zero-phase low-pass at the cutoff on every column of A and on b ("parallel filtering":
   the equation is linear in the parameters, so it still holds, and the rest of the noise goes);
   the filters' start-up (``EDGE`` samples) is dropped at each end.

Filtering θ once and differencing it keeps both sides on one filter. (Savitzky–Golay derivative
filters do not: their derivative and smoothing responses differ, and a 41-sample cubic one
biased I_a and m by 4–6 % on the acceptance run.) Samples where a brake current was commanded
(or up to ``settle`` samples after) are left out: a brake's torque is known only roughly (coil
lag, hysteresis, stick–slip), so the fit uses the brakes released.

The standard errors: σ² (AᵀA)⁻¹ with σ² = ‖r‖²/(N − p), as usual, and a Newey–West one that allows
for residuals correlated over the filter's window (the usual one then reads too small).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import lstsq
from scipy.signal import butter, sosfiltfilt

from estimator.dynamics import gravity_arm, model_tuple
from estimator.kinematics import Kinematics, WorkspaceError
from estimator.params import HOME, DeviceParams

NAMES = ("I_a", "m", "c_d", "arm_moment")
#: the angles' smoothing sits this many times above the fit's cutoff
PRE = 4.0
#: samples dropped at each end of a segment (the zero-phase filters' start-up)
EDGE = 100
#: [rad/s] RMS joint rate below which a log is taken as no motion at all
MIN_RATE = 0.05
UNITS = {"I_a": "kg·m²", "m": "kg", "c_d": "N·m·s/rad", "arm_moment": "kg·m"}


class IdentifyError(ValueError):
    """The data cannot identify the parameters; the message says why, in one line."""


@dataclass
class Fit:
    names: tuple[str, ...]
    value: np.ndarray
    se: np.ndarray  # σ² (AᵀA)⁻¹
    se_hac: np.ndarray  # Newey–West, bandwidth = the filter window
    residual_rms: float  # [N·m]
    relative_residual: float  # ‖r‖ / ‖b‖
    samples: int  # samples used (3 equations each)
    condition: float  # of the column-scaled regressor
    window: int  # the residuals' correlation length [samples] (Newey–West bandwidth)
    cutoff: float = 0.0  # the fit's low-pass [Hz]

    def as_dict(self, prior: DeviceParams | None = None) -> dict:
        out = {}
        for i, n in enumerate(self.names):
            d = {"value": float(self.value[i]), "standard_error": float(self.se[i]),
                 "standard_error_hac": float(self.se_hac[i]), "unit": UNITS[n]}
            if prior is not None:
                d["prior"] = float({"I_a": prior.I_a, "m": prior.m, "c_d": prior.c_d,
                                    "arm_moment": prior.arm_gravity_moment}[n])
            out[n] = d
        return {"parameters": out, "residual_rms_Nm": self.residual_rms,
                "relative_residual": self.relative_residual, "samples": self.samples,
                "condition_number": self.condition, "cutoff_hz": self.cutoff, "window": self.window}


def segments(k: np.ndarray, usable: np.ndarray, min_len: int) -> list[slice]:
    """Runs of consecutive sample numbers (no lost sample) where ``usable``, at least ``min_len`` long."""
    out, i, n = [], 0, len(k)
    while i < n:
        if not usable[i]:
            i += 1
            continue
        j = i + 1
        while j < n and usable[j] and k[j] == k[j - 1] + 1:
            j += 1
        if j - i >= min_len:
            out.append(slice(i, j))
        i = j
    return out


def _lowpass(x: np.ndarray, cutoff: float, dt: float) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass along the samples."""
    sos = butter(4, cutoff, fs=1.0 / dt, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def regressor(theta: np.ndarray, force: np.ndarray, params: DeviceParams, dt: float, cutoff: float,
              gravity: bool) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of one segment: 3 rows per sample kept (module docstring), columns NAMES[:p]."""
    kin = Kinematics(params)
    # the angles, smoothed well above the motion's band (the noise of the counts goes, the motion
    # stays); derivatives by central differences of the smoothed angles
    th = _lowpass(theta, min(PRE * cutoff, 0.4 / dt), dt)
    qd = np.gradient(th, dt, axis=0)
    qdd = np.empty_like(th)
    qdd[1:-1] = (th[2:] - 2.0 * th[1:-1] + th[:-2]) / dt**2
    qdd[0], qdd[-1] = qdd[1], qdd[-2]  # in the edge that is dropped below
    n = len(th)
    JinvT = np.empty((n, 3, 3))
    xdd = np.empty((n, 3))
    guess = HOME
    for i in range(n):
        xi, Ji = kin.fk_flat(tuple(th[i]), guess)
        Jm = np.array(Ji).reshape(3, 3)
        xd = np.linalg.solve(Jm, qd[i])
        hi = kin.evaluate(xi, tuple(xd))[2]  # J̇ ẋ, closed form: θ̈ = J ẍ + J̇ ẋ
        JinvT[i], xdd[i], guess = np.linalg.inv(Jm).T, np.linalg.solve(Jm, qdd[i] - np.array(hi)), xi
    g = np.array(params.gravity if gravity else (0.0, 0.0, 0.0))
    cols = [qdd, np.einsum("nij,nj->ni", JinvT, xdd - g), qd]
    if gravity:
        P = model_tuple(params)
        P1 = (P[0], P[1], P[2], 1.0, *P[4:])  # γ(θ): the arm term per unit arm moment
        cols.append(np.array([gravity_arm(tuple(t), P1, kin.G) for t in th]))
    b = np.einsum("nij,nj->ni", JinvT, force)
    # the same low-pass on every column and on b ("parallel filtering"): the equation is linear in
    # the parameters, so it still holds, and what is left of the noise goes
    cols = [_lowpass(c, cutoff, dt) for c in cols]
    b = _lowpass(b, cutoff, dt)
    keep = slice(EDGE, n - EDGE)  # the filters' start-up at both ends
    A = np.stack([c[keep].reshape(-1) for c in cols], axis=1)  # rows: sample-major, joint-minor
    return A, b[keep].reshape(-1)


def fit(A: np.ndarray, b: np.ndarray, window: int, names: tuple[str, ...]) -> Fit:
    """Least squares with column scaling; both standard errors (module docstring)."""
    p = A.shape[1]
    if A.shape[0] < 10 * p:
        raise IdentifyError(f"only {A.shape[0] // 3} usable samples: far too few to fit {p} parameters")
    scale = np.sqrt((A**2).mean(axis=0))
    if not np.all(scale > 0):
        bad = names[int(np.argmin(scale))]
        raise IdentifyError(f"the log does not excite '{bad}' at all (its column is zero): move the handle")
    As = A / scale
    sol, _, rank, sv = lstsq(As, b, lapack_driver="gelsd")
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf
    if rank < p or cond > 1e8:
        raise IdentifyError(f"the motion does not tell the parameters apart (condition number {cond:.3g}): "
                            "move the handle in all three directions, at several speeds")
    value = sol / scale
    r = b - As @ sol
    N = A.shape[0]
    sigma2 = float(r @ r) / (N - p)
    AtA_inv = np.linalg.inv(As.T @ As)
    se = np.sqrt(np.diag(AtA_inv) * sigma2) / scale
    # Newey–West over the samples (3 equations each), Bartlett weights up to one window
    u = (As * r[:, None]).reshape(-1, 3, p).sum(axis=1)
    S = u.T @ u
    for lag in range(1, window + 1):
        w = 1.0 - lag / (window + 1)
        G = u[lag:].T @ u[:-lag]
        S += w * (G + G.T)
    se_hac = np.sqrt(np.maximum(np.diag(AtA_inv @ S @ AtA_inv), 0.0)) / scale
    rel = float(np.linalg.norm(r) / np.linalg.norm(b))
    return Fit(names, value, se, se_hac, float(np.sqrt(r @ r / N)), rel, N // 3, cond, window)


def identify(k: np.ndarray, theta: np.ndarray, force: np.ndarray, command: np.ndarray, params: DeviceParams,
             dt: float, *, gravity: bool, cutoff: float = 15.0, settle: int = 50) -> Fit:
    """Fit the lumped parameters on the brake-released, force-referenced samples (module docstring)."""
    if not 0 < cutoff < 0.1 / dt:
        raise IdentifyError(f"--cutoff must be in (0, {0.1 / dt:g}) Hz (a tenth of the sample rate), "
                            f"got {cutoff}")
    window = int(round(1.0 / (cutoff * dt)))  # the residuals' correlation length, for Newey–West
    usable = np.isfinite(force).all(axis=1) & np.isfinite(theta).all(axis=1)
    if not usable.any():
        raise IdentifyError("the log has no TRUTH frames: a force reference is needed (the emulator's "
                            "--truth, or a handle force sensor's frames in their place)")
    braked = np.any(command > 0.0, axis=1)
    if braked.any():  # the brakes' torque is not known well: leave those samples (and the lag after) out
        idx = np.flatnonzero(braked)
        near = np.zeros(len(k), dtype=bool)
        for i in idx:
            near[i:i + settle + 1] = True
        usable &= ~near
    names = NAMES if gravity else NAMES[:3]
    rate = np.sqrt(np.mean(np.gradient(theta[usable], dt, axis=0) ** 2)) if usable.sum() > 2 else 0.0
    if not rate >= MIN_RATE:
        raise IdentifyError(f"the handle hardly moves (RMS joint rate {rate:.3g} rad/s, below {MIN_RATE:g}): "
                            "it does not determine the parameters; move it by hand in all directions")
    parts_A, parts_b = [], []
    for seg in segments(k, usable, 4 * EDGE):
        try:
            A, b = regressor(theta[seg], force[seg], params, dt, cutoff, gravity)
        except WorkspaceError as err:
            raise IdentifyError(f"the angles leave this device's workspace (wrong device file?): "
                                f"{err}") from None
        parts_A.append(A)
        parts_b.append(b)
    if not parts_A:
        raise IdentifyError(f"no run of {4 * EDGE} consecutive samples with a force reference and the "
                            "brakes released")
    out = fit(np.vstack(parts_A), np.concatenate(parts_b), window, names)
    out.cutoff = float(cutoff)
    return out


def identified_params(prior: DeviceParams, f: Fit) -> DeviceParams:
    """``prior`` with the fitted lumped values (the lumped convention of estimator/device_file.py)."""
    from dataclasses import replace

    v = dict(zip(f.names, map(float, f.value), strict=True))
    out = replace(prior, I_a_lumped=v["I_a"], m_lumped=v["m"], c_d=v["c_d"])
    if "arm_moment" in v:
        out = replace(out, arm_moment_lumped=v["arm_moment"])
    return out
