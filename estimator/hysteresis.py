"""Host side of the brake: desired torque magnitude → coil current.

Two brake maps with the same shape, ``init() -> state`` and ``step(state, tau) -> (state,
currents)`` (3-tuples; ``tau`` may be signed, only its magnitude is used: a brake resists in
whichever direction the joint moves):

* ``LinearBrakeMap`` — the ideal linear brake I = I_max · |τ| / τ_max (the default; S5/S6 run it
  against the hysteretic brake, "hysteresis unmodelled on the host", as in the paper).
* ``PreisachCompensator`` — the inverse of the host's *own* Preisach model, identified from data.

Identification (the host never reads the simulator's parameters): run a current sweep on the
brake, record (commanded current, torque) and fit the density by non-negative least squares.

1. ``sweep_forc`` — first-order reversal curves from zero: for every host level a_m = m/n · I_max
   ramp 0 → a_m → 0. The relay states visited are "on iff α < a and β ≤ b" for all edge pairs
   (a, b), so every weight of the n × n grid is identifiable. Ramps are slow (default 0.25 A/s),
   so the coil lag shifts the current by only rate·τ_L ≈ 5 mA (1 % of I_max) at τ_L = 20 ms.
2. ``identify_preisach`` — the model output is linear in the weights (y = φᵀ mu, φ the relay
   states), so mu ≥ 0 and the offset (drag) ≥ 0 come from ``scipy.optimize.nnls``. Samples with
   the same relay state are merged (mean torque, weight √count — the same least-squares problem,
   much smaller).
3. ``identify_coil_tau`` — optional: the coil time constant from a record of current steps, by a
   grid search over τ of the identified model's torque error. With it, the sweep can be re-fitted
   on the host's lagged-current estimate (``identify_preisach(..., coil_tau=τ, dt=dt)``) and the
   compensator pre-compensates the lag (dead-beat inverse of the discrete first-order lag).
4. ``identification_error`` — RMS / max torque error on a validation sweep not used for fitting
   (``sweep_validation``: random reversal points).

``calibrate(brake, params)`` runs 1–4 on anything with ``reset()``/``step(currents, dt)`` (the
emulated brake) and returns (model, report). Measured on the default emulated brake with n = 24:
validation RMS ≈ 3 mN·m (1.2 % of τ_max), max ≈ 11 mN·m (4.4 %) — mostly the host grid's
staircase (one step ≈ τ_max/24); coil τ identified 18.9 ms (truth 20 ms).

Pure numerics: no import of the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import nnls

from . import preisach
from .mat3 import Vec3
from .params import DeviceParams


class LinearBrakeMap:
    """Ideal linear brake model: I = I_max · clip(|τ| / τ_max, 0, 1)."""

    def __init__(self, params: DeviceParams) -> None:
        if params.brake_max_torque <= 0.0 or params.brake_max_current <= 0.0:
            raise ValueError("brake_max_torque and brake_max_current must be > 0")
        self.t_max = float(params.brake_max_torque)
        self.i_max = float(params.brake_max_current)
        self._k = self.i_max / self.t_max

    def __call__(self, tau: Vec3) -> Vec3:
        k, tm = self._k, self.t_max
        return (k * min(abs(tau[0]), tm), k * min(abs(tau[1]), tm), k * min(abs(tau[2]), tm))

    def init(self) -> Vec3:
        return (0.0, 0.0, 0.0)

    def step(self, state: Vec3, tau: Vec3) -> tuple[Vec3, Vec3]:
        """(state, currents); the state is the torque magnitudes the model expects [N·m]."""
        tm = self.t_max
        return (min(abs(tau[0]), tm), min(abs(tau[1]), tm), min(abs(tau[2]), tm)), self(tau)

    @staticmethod
    def torque(state: Vec3) -> Vec3:
        """Torque magnitudes the host expects from the command just issued [N·m]."""
        return state


# ---------------------------------------------------------------------------------------------
# Excitation sweeps (designed by the host)


def ramp_path(points: ArrayLike, rate: float, dt: float, hold: int = 5) -> NDArray[np.float64]:
    """Piecewise-linear path through ``points`` at |di/dt| = rate [A/s], sampled every dt."""
    if rate <= 0.0 or dt <= 0.0:
        raise ValueError(f"sweep needs rate > 0 and dt > 0, got rate={rate}, dt={dt}")
    pts = np.asarray(points, dtype=float)
    segs = [np.full(hold, pts[0])]
    for a, b in zip(pts[:-1], pts[1:], strict=False):
        k = max(1, int(math.ceil(abs(b - a) / (rate * dt))))
        segs.append(a + (b - a) * np.arange(1, k + 1) / k)
    segs.append(np.full(hold, pts[-1]))
    return np.concatenate(segs)


def sweep_forc(i_max: float, levels: int = 24, rate: float = 0.25, dt: float = 1e-3) -> NDArray:
    """Reversal curves 0 → a_m → 0 for a_m = m/levels · i_max, m = 1..levels [A]."""
    pts = [0.0]
    for m in range(1, levels + 1):
        pts += [m / levels * i_max, 0.0]
    return ramp_path(pts, rate, dt)


def sweep_validation(i_max: float, reversals: int = 30, rate: float = 0.25, dt: float = 1e-3,
                     seed: int = 1) -> NDArray:
    """Random alternating reversal points (a decaying/growing mix), from and back to 0 [A]."""
    rng = np.random.default_rng(seed)
    pts = [0.0]
    for _ in range(reversals):
        last = pts[-1]
        up = len(pts) % 2 == 1
        nxt = rng.uniform(last, i_max) if up else rng.uniform(0.0, last)
        pts.append(float(nxt))
    pts.append(0.0)
    return ramp_path(pts, rate, dt)


def sweep_steps(i_max: float, dt: float = 1e-3, hold: float = 0.25) -> NDArray:
    """Current steps 0 → ½ → 1 → 0.3 → 0.8 → 0 (× i_max), each held ``hold`` s, for the coil lag."""
    k = int(round(hold / dt))
    return np.concatenate([np.full(k, f * i_max) for f in (0.0, 0.5, 1.0, 0.3, 0.8, 0.0)])


def lag_filter(currents: ArrayLike, tau: float, dt: float) -> NDArray[np.float64]:
    """Host's first-order coil model I ← c + (I − c)·exp(−dt/τ) from I = 0 (τ = 0: identity)."""
    c = np.asarray(currents, dtype=float)
    if tau <= 0.0:
        return c.copy()
    from scipy.signal import lfilter

    a = math.exp(-dt / tau)
    return lfilter([1.0 - a], [1.0, -a], c, axis=0)


# ---------------------------------------------------------------------------------------------
# Identified model


@dataclass(frozen=True)
class HostPreisachModel:
    """The host's brake model: torque [N·m] = offset + Σ mu ⊙ S(u), u = I_coil / i_max."""

    mu: NDArray[np.float64]  # (n, n) lower triangular, ≥ 0 [N·m]
    offset: float  # drag [N·m]
    i_max: float  # current normalisation [A]
    coil_tau: float = 0.0  # host's coil time constant estimate [s] (0 = not modelled)
    fit_rms: float = float("nan")  # RMS torque residual on the fitting sweep [N·m]

    @property
    def n(self) -> int:
        return int(self.mu.shape[0])

    def preisach(self, batch: int = 1) -> preisach.Preisach:
        return preisach.Preisach(self.mu, self.offset, batch=batch)

    def with_coil_tau(self, tau: float) -> HostPreisachModel:
        return replace(self, coil_tau=float(tau))

    def predict(self, currents: ArrayLike, dt: float = 1e-3, lag: bool = True) -> NDArray:
        """Torque (T,) for commanded currents (T,), from the demagnetised state [N·m].

        With ``lag`` the host's coil model (``coil_tau``) filters the commands first.
        """
        i = lag_filter(currents, self.coil_tau if lag else 0.0, dt)
        u = np.clip(np.asarray(i, float) / self.i_max, 0.0, 1.0)
        return self.preisach().simulate(u)[1][:, 0]

    def compensator(self, dt: float = 1e-3) -> PreisachCompensator:
        return PreisachCompensator(self, dt=dt)


def identify_preisach(
    currents: ArrayLike,
    torques: ArrayLike,
    n: int = 24,
    i_max: float | None = None,
    coil_tau: float = 0.0,
    dt: float = 1e-3,
    drag: float | None = None,
) -> HostPreisachModel:
    """Fit the host's n × n Preisach density (and drag offset) to a recorded sweep by NNLS.

    ``currents`` (T,) are the commanded currents [A], ``torques`` (T,) the measured magnitudes
    [N·m]. ``i_max`` normalises the current (default: the sweep's maximum). With ``coil_tau`` > 0
    the commands are passed through the host's lag model first. ``drag`` [N·m], if measured
    separately (torque at zero current), fixes the offset instead of fitting it: the fit would
    trade it against the lowest relays' weights, which biases the torque at low current. The
    sweep must pass through
    (near) zero current before the informative part: samples before the first u < ½/n (where
    every relay is off whatever the history) are dropped.
    """
    i = np.asarray(currents, dtype=float)
    y = np.asarray(torques, dtype=float)
    if i.ndim != 1 or i.shape != y.shape:
        raise ValueError(f"currents and torques must be 1-D of equal length, got {i.shape}, {y.shape}")
    if not (np.all(np.isfinite(i)) and np.all(np.isfinite(y))):
        raise ValueError("sweep data must be finite")
    i_max = float(np.max(i)) if i_max is None else float(i_max)
    if i_max <= 0.0:
        raise ValueError(f"i_max must be > 0 A, got {i_max}")
    u = np.clip(lag_filter(i, coil_tau, dt) / i_max, 0.0, 1.0)
    lv = preisach.grid_levels(n)
    start = np.flatnonzero(u < lv[0])
    if start.size == 0:
        raise ValueError("the sweep never reaches (near) zero current: the initial relay state is unknown")
    u, y = u[start[0]:], y[start[0]:]
    _, _, counts = preisach.Preisach(np.zeros((n, n))).simulate(u, keep_states=True)
    counts = counts[:, 0, :]
    uniq, inv, cnt = np.unique(counts, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    ymean = np.bincount(inv, weights=y) / cnt
    if uniq.shape[0] < 2:
        raise ValueError("the sweep visits fewer than two relay states: nothing to identify")
    offset = None if drag is None else float(drag)
    phi = preisach.counts_to_regressor(uniq)
    w = np.sqrt(cnt)
    if offset is None:
        A = np.hstack([phi, np.ones((phi.shape[0], 1))])
        sol, _ = nnls(A * w[:, None], ymean * w, maxiter=50 * A.shape[1])
        offset, weights = float(sol[-1]), sol[:-1]
    else:
        A = phi
        weights, _ = nnls(A * w[:, None], (ymean - offset) * w, maxiter=50 * A.shape[1])
    mu = preisach.tril_to_matrix(weights, n)
    resid = phi @ weights + offset - ymean
    sse = float(np.sum(cnt * resid**2) + np.sum((y - ymean[inv]) ** 2))
    return HostPreisachModel(mu=mu, offset=offset, i_max=i_max, coil_tau=float(coil_tau),
                             fit_rms=math.sqrt(sse / y.size))


def identification_error(model: HostPreisachModel, currents: ArrayLike, torques: ArrayLike,
                         max_torque: float, dt: float = 1e-3) -> dict:
    """Torque error of the model on a record (from the demagnetised state): N·m and % of max."""
    pred = model.predict(currents, dt=dt)
    e = pred - np.asarray(torques, dtype=float)
    rms, mx = float(np.sqrt(np.mean(e**2))), float(np.max(np.abs(e)))
    return {"rms_Nm": rms, "max_Nm": mx, "rms_pct": 100.0 * rms / max_torque,
            "max_pct": 100.0 * mx / max_torque}


def identify_coil_tau(model: HostPreisachModel, currents: ArrayLike, torques: ArrayLike,
                      dt: float = 1e-3, tau_max: float = 0.1, steps: int = 201) -> float:
    """Coil time constant [s] minimising the model's torque error on a step record.

    Grid search over τ ∈ [0, tau_max] (the error is a staircase in τ because the model is, so a
    derivative-based search would stall), refined once around the best grid point.
    """
    i = np.asarray(currents, dtype=float)
    y = np.asarray(torques, dtype=float)
    if i.ndim != 1 or i.shape != y.shape:
        raise ValueError("currents and torques must be 1-D of equal length")

    def cost(taus: NDArray) -> NDArray:
        U = np.column_stack([lag_filter(i, t, dt) for t in taus]) / model.i_max
        _, yy, _ = model.preisach(batch=len(taus)).simulate(np.clip(U, 0.0, 1.0))
        return np.mean((yy - y[:, None]) ** 2, axis=0)

    grid = np.linspace(0.0, tau_max, steps)
    best = grid[int(np.argmin(cost(grid)))]
    h = grid[1] - grid[0]
    fine = np.clip(np.linspace(best - h, best + h, 41), 0.0, None)
    return float(fine[int(np.argmin(cost(fine)))])


def calibrate(brake, params: DeviceParams, n: int = 24, dt: float = 1e-3, rate: float = 0.25,
              lag: bool = True) -> tuple[HostPreisachModel, dict]:
    """The host's whole identification procedure on a brake it can drive and measure.

    ``brake`` is anything with ``reset()`` and ``step(currents, dt) -> torques`` (the emulated
    brake in tests and the offline runner; on hardware, a torque-sensor test rig). Joint 0 is
    swept. Runs the FORC sweep, fits the density, identifies the coil lag from current steps and
    re-fits on the lagged currents (``lag``), and reports the error on a validation sweep.
    Returns (model, report) with the report in SI and % of ``params.brake_max_torque``.
    """
    imax = params.brake_max_current

    def record(cur: NDArray) -> NDArray:
        brake.reset()
        return np.array([brake.step((c, c, c), dt)[0] for c in cur])

    # drag: the torque after zero current has been held long enough for the coil to empty
    drag = float(record(np.zeros(int(round(0.3 / dt))))[-1])
    i_fit = sweep_forc(imax, levels=n, rate=rate, dt=dt)
    t_fit = record(i_fit)
    model = identify_preisach(i_fit, t_fit, n=n, i_max=imax, drag=drag)
    tau = 0.0
    if lag:
        i_st = sweep_steps(imax, dt=dt)
        tau = identify_coil_tau(model, i_st, record(i_st), dt=dt)
        model = identify_preisach(i_fit, t_fit, n=n, i_max=imax, coil_tau=tau, dt=dt, drag=drag)
    i_val = sweep_validation(imax, rate=rate, dt=dt)
    err = identification_error(model, i_val, record(i_val), params.brake_max_torque, dt=dt)
    report = {"n": n, "fit_samples": int(i_fit.size), "validation_samples": int(i_val.size),
              "coil_tau_s": tau, "drag_Nm": model.offset, "fit_rms_Nm": model.fit_rms,
              **{f"validation_{k}": v for k, v in err.items()}}
    return model, report


# ---------------------------------------------------------------------------------------------
# Inverse for compensation


class PreisachCompensator:
    """Stateful inverse of a ``HostPreisachModel`` for the three brakes.

    state = (relay row counts (3, n), modelled coil currents 3-tuple [A]). Each step bisects on the
    current with trial updates of the relay state (``Preisach.invert``: the trial output is
    monotone in the input for mu ≥ 0), then commits. With ``model.coil_tau`` > 0 the setpoint is
    the dead-beat inverse of the host's discrete coil lag, c = (I_des − a I_prev)/(1 − a),
    a = exp(−dt/τ), clipped to [0, i_max]; the relay state is then committed with the current the
    coil actually reaches.
    """

    def __init__(self, model: HostPreisachModel, dt: float = 1e-3) -> None:
        if dt <= 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        self.model = model
        self.p = model.preisach(batch=3)
        self.i_max = model.i_max
        self.a = math.exp(-dt / model.coil_tau) if model.coil_tau > 0.0 else 0.0
        self._lv, self._P, self._off = self.p.levels, self.p.P, self.p.offset

    def init(self) -> tuple:
        """(relay row counts, modelled coil currents [A], modelled torque magnitudes [N·m])."""
        off = float(self._off[0])
        return self.p.init(), (0.0, 0.0, 0.0), (off, off, off)

    @staticmethod
    def torque(state: tuple) -> Vec3:
        """Torque magnitudes the host model expects from the command just issued (incl. drag)."""
        return state[2]

    def step(self, state: tuple, tau: Vec3) -> tuple[tuple, Vec3]:
        counts, i_prev = state[0], state[1]
        target = np.array((abs(tau[0]), abs(tau[1]), abs(tau[2])))
        c = counts.copy()
        u = np.empty(3)
        y = np.empty(3)
        preisach.invert_kernel(c, target, self._lv, self._P, self._off, u, y)
        imax, a = self.i_max, self.a
        if a == 0.0:
            i_des = (float(u[0]) * imax, float(u[1]) * imax, float(u[2]) * imax)
            return (c, i_des, (float(y[0]), float(y[1]), float(y[2]))), i_des
        # plain floats: numpy per-element calls would cost more than the whole inversion
        cmd, i_new, short = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], False
        for k in range(3):
            ip = i_prev[k]
            ck = (float(u[k]) * imax - a * ip) / (1.0 - a)
            if ck < 0.0 or ck > imax:
                ck = 0.0 if ck < 0.0 else imax
                short = True
            cmd[k] = ck
            i_new[k] = ck + (ip - ck) * a
        if short:
            # saturated: the coil falls short of I_des; commit what it really reaches
            c = counts.copy()
            un = np.array(i_new) / imax
            preisach.step_kernel(c, un, self._lv, self._P, self._off, c, y)
        return (c, tuple(i_new), (float(y[0]), float(y[1]), float(y[2]))), (cmd[0], cmd[1], cmd[2])
