"""The simulated particle brakes of the three actuated joints (the truth the host never reads).

Signal path per joint, every call to ``step(currents, dt)``:

1. **Current driver** — the setpoint is clipped to [0, brake_max_current] (a unipolar driver;
   the brake cannot do more than saturate).
2. **Coil lag** — first-order, τ_L dI/dt = I_cmd − I, integrated exactly for a setpoint held over
   dt: I ← I_cmd + (I − I_cmd)·exp(−dt/τ_L). Default τ_L = 20 ms (within the 10–50 ms range
   usual for small particle brakes, docs/brakes.md; vendors list the 63 %
   step time as a spec). The torque returned is the one for the coil current at the end of the
   interval, to be held over the next one.
3. **Hysteresis** — a discretised Preisach model (``estimator.preisach``) of the normalised coil
   current u = I / brake_max_current on an n × n relay grid (default n = 200, fine enough that the
   truth's staircase is small; the host identifies its own, coarser model).
4. **Torque** — magnitude T = T_drag + (brake_max_torque − T_drag)·y, y ∈ [0, 1] the Preisach
   output (total density 1), so the full current gives exactly ``brake_max_torque``. The drag
   T_drag (default 0.0025 N·m, 1 % of the default max torque) is the residual, non-excited torque
   of the powder (vendors list it as a spec). The direction (opposing the motion) and stick–slip
   are the plant's business, not the brake's.

**Density** (Preisach weights, in normalised current; α up-, β down-threshold, w = α − β ≥ 0):

    mu(α, β) ∝ α^p · exp(−½ ((w − w0)/σ_w)²)      (irreversible part, total 1 − r)
    mu(α, α) += r / n                              (reversible part on the diagonal)

with w0 = 0.15, σ_w = 0.07 (the loop is ≈ 15 % of the current range wide), p = 1 (more weight at
high up-thresholds: the ascending branch sags) and r = 0.2. This gives the shape of the paper's
Fig. 3(b): on rising current the torque lags well below the linear command (relative to it:
−60 % at 5 % current, −69 % at 10–20 %, −51 % at 40 %, −17 % at 80 %; the drag keeps it from
reaching −100 % at zero), so the relative error is largest at low torque; the descending branch
lies above the ascending one (−37 % at 10 %, −20 % at 40 %, +9 % at 80 %: above the line only
near the top). Below the command on both branches at low torque, as the paper reports for S5/S6.
It is deliberately strong, as the paper's ("exaggerated effects of modelled hysteresis").
``tools/report/figures_hysteresis.py`` draws it.

``hysteresis=False`` replaces step 3 by y = u (an ideal linear brake with the same maximum torque,
coil lag and drag); ``ParticleBrake.ideal(params)`` also removes the lag and the drag, so the
torque is exactly the host's linear map (S1–S4).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from estimator import preisach
from estimator.mat3 import Vec3
from estimator.params import DeviceParams


@dataclass(frozen=True)
class BrakeConfig:
    """Parameters of the simulated brake that DeviceParams does not hold (SI; see module doc)."""

    coil_tau: float = 0.020  # first-order coil time constant τ_L [s]; 0 = no lag
    drag_torque: float = 0.0025  # residual non-excited torque [N·m]
    n: int = 200  # Preisach thresholds per axis
    w0: float = 0.15  # mean relay width α − β [normalised current]
    sigma_w: float = 0.07  # spread of relay widths
    skew: float = 1.0  # exponent p of the α^p weighting (ascending-branch sag)
    reversible: float = 0.2  # share r of the density on the diagonal (α = β)


def brake_density(cfg: BrakeConfig) -> np.ndarray:
    """The truth's Preisach weight matrix (n, n), lower triangular, summing to 1."""
    if not 0.0 <= cfg.reversible <= 1.0:
        raise ValueError(f"reversible share must be in [0, 1], got {cfg.reversible}")
    if cfg.sigma_w <= 0.0:
        raise ValueError(f"sigma_w must be > 0, got {cfg.sigma_w}")
    lv = preisach.grid_levels(cfg.n)
    a, b = lv[:, None], lv[None, :]
    w = a - b
    irr = np.where(w > 0, a**cfg.skew * np.exp(-0.5 * ((w - cfg.w0) / cfg.sigma_w) ** 2), 0.0)
    mu = irr / irr.sum() * (1.0 - cfg.reversible)
    mu[np.diag_indices(cfg.n)] += cfg.reversible / cfg.n
    return mu


class ParticleBrake:
    """Three particle brakes: ``step(currents [A], dt [s]) -> torque magnitudes [N·m]``."""

    def __init__(self, params: DeviceParams, hysteresis: bool = True,
                 config: BrakeConfig | None = None) -> None:
        cfg = config or BrakeConfig()
        if cfg.coil_tau < 0.0:
            raise ValueError(f"coil_tau must be ≥ 0 s, got {cfg.coil_tau}")
        if not 0.0 <= cfg.drag_torque < params.brake_max_torque:
            raise ValueError(f"drag_torque must be in [0, brake_max_torque), got {cfg.drag_torque}")
        if params.brake_max_current <= 0.0 or params.brake_max_torque <= 0.0:
            raise ValueError("brake_max_current and brake_max_torque must be > 0")
        self.params = params
        self.config = cfg
        self.hysteresis = bool(hysteresis)
        self.i_max = float(params.brake_max_current)
        self.t_drag = float(cfg.drag_torque)
        self.t_span = float(params.brake_max_torque) - self.t_drag
        self.model = preisach.Preisach(brake_density(cfg), batch=3)
        self._levels, self._P, self._off = self.model.levels, self.model.P, self.model.offset
        self._u = np.zeros(3)
        self._y = np.zeros(3)
        self._dt_cached = -1.0
        self._decay = 0.0
        self.reset()

    @classmethod
    def ideal(cls, params: DeviceParams) -> ParticleBrake:
        """Linear, lag-free, drag-free brake: T = brake_max_torque · I / brake_max_current."""
        return cls(params, hysteresis=False, config=BrakeConfig(coil_tau=0.0, drag_torque=0.0))

    def reset(self) -> None:
        """Coil de-energised, powder demagnetised (all relays off)."""
        self._i = [0.0, 0.0, 0.0]
        self._c = self.model.init()
        self.torque: Vec3 = (self.t_drag, self.t_drag, self.t_drag)

    @property
    def coil_current(self) -> Vec3:
        """Coil currents at the end of the last step [A]."""
        return (self._i[0], self._i[1], self._i[2])

    def step(self, currents: Vec3, dt: float) -> Vec3:
        """Hold the current setpoints over dt; return the torque magnitudes at its end [N·m]."""
        if dt != self._dt_cached:
            if not dt > 0.0:
                raise ValueError(f"brake step needs dt > 0 s, got {dt}")
            tau = self.config.coil_tau
            self._decay = math.exp(-dt / tau) if tau > 0.0 else 0.0
            self._dt_cached = dt
        a, imax, i, u = self._decay, self.i_max, self._i, self._u
        for k in range(3):
            c = currents[k]
            if not c > 0.0:  # also catches NaN
                if c != c:
                    raise ValueError(f"brake current setpoint is NaN: {currents!r}")
                c = 0.0
            elif c > imax:
                c = imax
            i[k] = c + (i[k] - c) * a
            u[k] = i[k] / imax
        if self.hysteresis:
            preisach.step_kernel(self._c, u, self._levels, self._P, self._off, self._c, self._y)
            y = self._y
        else:
            y = u
        d, s = self.t_drag, self.t_span
        self.torque = (d + s * float(y[0]), d + s * float(y[1]), d + s * float(y[2]))
        return self.torque

    def run(self, currents: np.ndarray, dt: float) -> np.ndarray:
        """Step through setpoints (T, 3) or (T,) (same on all joints); torques (T, 3) [N·m]."""
        c = np.asarray(currents, dtype=float)
        if c.ndim == 1:
            c = np.repeat(c[:, None], 3, axis=1)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"currents must be (T,) or (T, 3), got {np.shape(currents)}")
        out = np.empty_like(c)
        for t in range(c.shape[0]):
            out[t] = self.step((c[t, 0], c[t, 1], c[t, 2]), dt)
        return out


def _median_us(fn, calls: int) -> float:
    ts = np.empty(calls)
    clock = time.perf_counter_ns
    for k in range(calls):
        t0 = clock()
        fn(k)
        ts[k] = clock() - t0
    return float(np.median(ts) / 1e3)


def add_bench_brake_args(parser) -> None:
    parser.add_argument("--calls", type=int, default=5000, help="timed calls per measurement")


def bench_brake(args=None, calls: int = 5000) -> dict:
    """Median cost per 1 ms sample (all three joints) of the brake and the host compensator [µs]."""
    from estimator.hysteresis import LinearBrakeMap, identify_preisach, sweep_forc

    p = DeviceParams()
    calls = int(getattr(args, "calls", None) or calls)
    dt = 1e-3
    wave = 0.5 * p.brake_max_current * (1.0 + np.sin(np.arange(calls) * 2 * np.pi * dt))
    brake = ParticleBrake(p)
    brake.step((0.0, 0.0, 0.0), dt)
    out = {"calls": calls}
    out["brake_step_us"] = _median_us(lambda k: brake.step((wave[k], wave[k], wave[k]), dt), calls)
    lin = ParticleBrake(p, hysteresis=False)
    out["brake_step_linear_us"] = _median_us(lambda k: lin.step((wave[k], wave[k], wave[k]), dt), calls)

    # host compensator on a model identified from a (short) sweep on this brake
    i_fit = sweep_forc(p.brake_max_current, levels=24, rate=2.0, dt=dt)
    brake.reset()
    model = identify_preisach(i_fit, brake.run(i_fit, dt)[:, 0], n=24, i_max=p.brake_max_current)
    comp = model.with_coil_tau(0.02).compensator(dt=dt)  # the lag pre-compensating path
    st = [comp.init()]
    tau = 0.5 * p.brake_max_torque * (1.0 + np.sin(np.arange(calls) * 2 * np.pi * dt))

    def cstep(k):
        st[0], _ = comp.step(st[0], (tau[k], tau[k], tau[k]))

    out["compensator_step_us"] = _median_us(cstep, calls)
    lm = LinearBrakeMap(p)
    out["linear_map_step_us"] = _median_us(lambda k: lm.step(None, (tau[k], tau[k], tau[k])), calls)
    return out


def brake_for_scenario(hysteresis: bool, params: DeviceParams) -> ParticleBrake:
    """The simulated brake a scenario runs on, for the offline runner and the emulator alike:
    the hysteretic particle brake when the scenario asks for hysteresis, else the ideal one."""
    return ParticleBrake(params, hysteresis=True) if hysteresis else ParticleBrake.ideal(params)

