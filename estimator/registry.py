"""The estimators by name: the one table the daemon's config, the offline runner, ``haptics report``,
the demo, the HIL plugin and the benchmarks read. A new estimator is one entry here.

Two kinds (``estimator.observers``):

* the paper's **observers** (``ndo``, ``ndo_best``, ``momentum``, and ``momentum_lead``, the
  momentum observer's explicit discretisation at K·dt = 1), fed θ̇ by ideal sensing or the host's
  velocity filter. Their gain, unless one is given, is set **per sensing**: with ideal sensing
  (and noise-free ``bits`` > 16) the scenario's ``observer`` table
  (:class:`~estimator.scenario.ObserverGains`, the ideal-sensing rule: the fastest error pole at
  5/dt); with encoders behind the Kalman velocity filter, :func:`encoder_gain` — the
  ideal-sensing gains pass the filter's noise straight through (momentum at 5000 1/s: S1 43° at 14
  bits). ``ndo`` is the paper-like gain and keeps it for every sensing;
* the **joint-state estimators** of ``estimator.jump_kf`` (``jkf``, ``jkf_rate``, ``jkf_brake``),
  which estimate θ̇ from the angles themselves (no velocity filter) and have a fixed noise rule
  for the encoder resolution instead of a gain;
* ``auto`` (``estimator.imm``): those three rules as the modes of one Interacting Multiple Model
  filter, one fixed configuration for every task (the default of the daemon, the demo and the HIL
  plugin); it also says how sure it is (``F_hat_std``, ``held``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .imm import AutoIMM
from .jump_kf import JumpKF
from .observers import NDO, MomentumLeadObserver, MomentumObserver, Observer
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
    #: it estimates θ̇ itself from the angles (no velocity filter; estimator.observers.JointStateEstimator)
    joint_state: bool = False
    #: its gain with encoders of ``bits`` ≤ 16 behind the Kalman velocity filter (None: the ideal gain)
    encoder_gain: Callable[[int], float] | None = None

    @property
    def has_gain(self) -> bool:
        return self.gain_field is not None


#: the encoder-sensing rule of the paper's observers: the 14-bit gain, chosen on a grid by the mean
#: error of S1–S6 (S5, S6 compensated) relative to the paper (momentum 20…5000 1/s: best 200; NDO
#: 0.002…0.4 kg·m²/s: best 0.02), doubling every two bits. On the same grid the best were momentum
#: 100 / 200 / 200–500 and NDO 0.02 / 0.02 / 0.05 at 12 / 14 / 16 bits (docs/estimators.md).
ENCODER_GAIN_14 = {"momentum": 200.0, "ndo_best": 0.02}


def encoder_gain(name: str, bits: int) -> float:
    """The rule's gain of ``name`` for ``bits``-bit encoders (see ENCODER_GAIN_14)."""
    return ENCODER_GAIN_14[name] * 2.0 ** ((bits - 14) / 2.0)


def _rule(name: str, summary: str, factory: Callable[..., JumpKF]) -> EstimatorSpec:
    return EstimatorSpec(name, summary, lambda params, bits, dt, gain: factory(params.c_d, bits, dt),
                         joint_state=True)


ESTIMATORS: dict[str, EstimatorSpec] = {spec.name: spec for spec in (
    EstimatorSpec("auto", "IMM over jkf, jkf_rate and jkf_brake, one configuration for every task; "
                  "reports F_hat_std and held joints", lambda p, bits, dt, gain: AutoIMM(p.c_d, bits, dt),
                  joint_state=True),
    EstimatorSpec("ndo", "the paper's nonlinear disturbance observer, paper-like gain c [kg·m²/s]",
                  lambda p, bits, dt, gain: NDO(gain), "ndo_gain"),
    EstimatorSpec("ndo_best", "the same NDO with the fastest gain that keeps its error pole at 5/dt",
                  lambda p, bits, dt, gain: NDO(gain), "ndo_best_gain",
                  encoder_gain=lambda bits: encoder_gain("ndo_best", bits)),
    EstimatorSpec("momentum", "De Luca's generalized-momentum observer, gain K [1/s]",
                  lambda p, bits, dt, gain: MomentumObserver(gain, p.c_d), "momentum_gain",
                  encoder_gain=lambda bits: encoder_gain("momentum", bits)),
    EstimatorSpec("momentum_lead", "the momentum observer explicit at K·dt = 1: a half-sample lead, no lag "
                  "for smooth forces", lambda p, bits, dt, gain: MomentumLeadObserver(dt, p.c_d)),
    _rule("jkf", "augmented Kalman filter + GLR jumps, task-space force random walk (steady forces)",
          JumpKF.steady),
    _rule("jkf_rate", "augmented Kalman filter + GLR jumps, joint torque and its rate (smooth forces)",
          JumpKF.tracking),
    _rule("jkf_brake", "jkf_rate's model with the brakes in it; releases brakes of doubtful direction",
          JumpKF.brake_aware),
)}
NAMES: tuple[str, ...] = tuple(ESTIMATORS)
#: the paper's observers (a gain, fed θ̇) and the joint-state estimators (a fixed rule)
PAPER_OBSERVERS: tuple[str, ...] = tuple(n for n, s in ESTIMATORS.items() if not s.joint_state)
JOINT_STATE: tuple[str, ...] = tuple(n for n, s in ESTIMATORS.items() if s.joint_state)


def spec(name: str) -> EstimatorSpec:
    """The entry of ``name``; a ValueError lists the known names."""
    try:
        return ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator {name!r}: expected one of {', '.join(NAMES)}") from None


#: above this many bits an encoder is "noise-free" (offline checks only): the ideal-sensing gains apply
WIRE_BITS = 16


def default_gain(name: str, gains: ObserverGains | None = None, bits: int = 24) -> float | None:
    """The gain ``name`` runs with by default for ``bits``-bit sensing (24: ideal): the encoder
    rule for a real encoder (``bits`` ≤ 16), else the scenario's ideal gain (else the paper
    defaults); None for a fixed rule."""
    s = spec(name)
    if s.gain_field is None:
        return None
    if s.encoder_gain is not None and bits <= WIRE_BITS:
        return float(s.encoder_gain(bits))
    return float(getattr(gains or ObserverGains(), s.gain_field))


def make_estimator(name: str, params: DeviceParams, *, bits: int = 24, dt: float = 1e-3,
                   gains: ObserverGains | None = None, gain: float | None = None) -> Observer:
    """The estimator ``name`` for a device; ``bits``: the encoder resolution a joint-state estimator is
    built for (24: ideal angles); ``gain`` overrides the scenario's ``gains`` (paper observers only)."""
    s = spec(name)
    if gain is not None and not s.has_gain:
        raise ValueError(f"{name} has no gain (a fixed rule sets it: estimator/registry.py)")
    return s.make(params, bits, dt, default_gain(name, gains, bits) if gain is None else float(gain))
