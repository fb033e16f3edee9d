"""The estimators by name: the one table the daemon's config, the offline runner, ``haptics report``,
the demo, the HIL plugin and the benchmarks read. A new estimator is one entry here.

Two kinds (``estimator.observers``):

* the paper's **observers** (``ndo``, ``ndo_best``, ``momentum``), fed θ̇ by ideal sensing or the
  host's velocity filter; their gain comes from the scenario's ``observer`` table
  (:class:`~estimator.scenario.ObserverGains`) unless one is given;
* the **joint-state estimators** of ``estimator.jump_kf`` (``jkf``, ``jkf_rate``, ``jkf_brake``),
  which estimate θ̇ from the angles themselves (no velocity filter) and have a fixed noise rule
  for the encoder resolution instead of a gain.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .jump_kf import JumpKF
from .observers import NDO, MomentumObserver, Observer
from .params import DeviceParams
from .scenario import ObserverGains


@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator: how to build it, and what it needs."""

    name: str
    summary: str  # one line, for --help and the docs
    #: (params, encoder bits, dt, gain) -> the observer; ``gain`` is None for a fixed rule
    make: Callable[[DeviceParams, int, float, float | None], Observer]
    #: the ObserverGains field holding its default gain; None: a fixed rule, no gain
    gain_field: str | None = None

    @property
    def has_gain(self) -> bool:
        return self.gain_field is not None


def _rule(factory: Callable[..., JumpKF]) -> Callable[[DeviceParams, int, float, float | None], Observer]:
    return lambda params, bits, dt, gain: factory(params.c_d, bits, dt)


ESTIMATORS: dict[str, EstimatorSpec] = {spec.name: spec for spec in (
    EstimatorSpec("ndo", "the paper's nonlinear disturbance observer, paper-like gain c [kg·m²/s]",
                  lambda p, bits, dt, gain: NDO(gain), "ndo_gain"),
    EstimatorSpec("ndo_best", "the same NDO with the fastest gain that keeps its error pole at 5/dt",
                  lambda p, bits, dt, gain: NDO(gain), "ndo_best_gain"),
    EstimatorSpec("momentum", "De Luca's generalized-momentum observer, gain K [1/s]",
                  lambda p, bits, dt, gain: MomentumObserver(gain, p.c_d), "momentum_gain"),
    EstimatorSpec("jkf", "augmented Kalman filter + GLR jumps, task-space force random walk "
                  "(steady forces)", _rule(JumpKF.steady)),
    EstimatorSpec("jkf_rate", "augmented Kalman filter + GLR jumps, joint torque and its rate "
                  "(smooth forces)", _rule(JumpKF.tracking)),
    EstimatorSpec("jkf_brake", "jkf_rate's model with the brakes in it; releases brakes of doubtful "
                  "direction", _rule(JumpKF.brake_aware)),
)}
NAMES: tuple[str, ...] = tuple(ESTIMATORS)
#: the paper's observers (a gain, fed θ̇) and the joint-state estimators (a fixed rule)
PAPER_OBSERVERS: tuple[str, ...] = tuple(n for n, s in ESTIMATORS.items() if s.has_gain)
JOINT_STATE: tuple[str, ...] = tuple(n for n, s in ESTIMATORS.items() if not s.has_gain)


def spec(name: str) -> EstimatorSpec:
    """The entry of ``name``; a ValueError lists the known names."""
    try:
        return ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator {name!r}: expected one of {', '.join(NAMES)}") from None


def default_gain(name: str, gains: ObserverGains | None = None) -> float | None:
    """The gain ``name`` runs with by default (the scenario's, else the paper defaults); None for a rule."""
    s = spec(name)
    return None if s.gain_field is None else float(getattr(gains or ObserverGains(), s.gain_field))


def make_estimator(name: str, params: DeviceParams, *, bits: int = 24, dt: float = 1e-3,
                   gains: ObserverGains | None = None, gain: float | None = None) -> Observer:
    """The estimator ``name`` for a device; ``bits``: the encoder resolution a joint-state estimator is
    built for (24: ideal angles); ``gain`` overrides the scenario's ``gains`` (paper observers only)."""
    s = spec(name)
    if gain is not None and not s.has_gain:
        raise ValueError(f"{name} has no gain (its noise rule is fixed, estimator/jump_kf.py)")
    return s.make(params, bits, dt, default_gain(name, gains) if gain is None else float(gain))
