"""Force waveforms of time: the operator profiles and desired forces of the scenarios.

Each waveform is a pure function of t [s] returning a force [N]. An axis is a sum of waveforms.
Square waves and steps are discontinuous; ``edges(duration)`` lists those instants, so metrics
can treat the samples right after an edge separately. At an edge the value is the one *after*
the jump (t ≥ edge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_EPS = 1e-9  # time rounding, so an edge that falls on a sample is taken as after the jump


@dataclass(frozen=True)
class Sine:
    amplitude: float
    frequency: float
    phase: float = 0.0  # [rad]
    offset: float = 0.0

    def __call__(self, t: float) -> float:
        return self.offset + self.amplitude * math.sin(2 * math.pi * self.frequency * t + self.phase)

    def edges(self, duration: float) -> list[float]:
        return []


@dataclass(frozen=True)
class Square:
    """+amplitude for the first half of each period (after ``phase``), −amplitude after."""

    amplitude: float
    frequency: float
    phase: float = 0.0  # [rad]
    offset: float = 0.0

    def __call__(self, t: float) -> float:
        u = (self.frequency * t + self.phase / (2 * math.pi) + _EPS) % 1.0
        return self.offset + (self.amplitude if u < 0.5 else -self.amplitude)

    def edges(self, duration: float) -> list[float]:
        t0 = -self.phase / (2 * math.pi * self.frequency)
        half = 0.5 / self.frequency
        k = math.ceil((0.0 - t0) / half - 1e-9)
        out = []
        while (te := t0 + k * half) <= duration + 1e-12:
            if te > -1e-12:  # t = 0 counts: the force jumps from rest
                out.append(max(te, 0.0))
            k += 1
        return out


@dataclass(frozen=True)
class Multisine:
    amplitudes: tuple[float, ...]
    frequencies: tuple[float, ...]
    phases: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if len(self.amplitudes) != len(self.frequencies):
            raise ValueError("multisine: 'amplitudes' and 'frequencies' must have equal length")
        if self.phases and len(self.phases) != len(self.amplitudes):
            raise ValueError("multisine: 'phases' must be empty or as long as 'amplitudes'")

    def __call__(self, t: float) -> float:
        ph = self.phases or (0.0,) * len(self.amplitudes)
        return sum(
            a * math.sin(2 * math.pi * f * t + p)
            for a, f, p in zip(self.amplitudes, self.frequencies, ph, strict=True)
        )

    def edges(self, duration: float) -> list[float]:
        return []


@dataclass(frozen=True)
class Step:
    amplitude: float
    time: float = 0.0

    def __call__(self, t: float) -> float:
        return self.amplitude if t + _EPS >= self.time else 0.0

    def edges(self, duration: float) -> list[float]:
        return [self.time] if 0.0 < self.time <= duration else []


@dataclass(frozen=True)
class RampIn:
    """Linear rise from 0 at ``start`` to ``amplitude`` at ``start + duration``, then held."""

    amplitude: float
    duration: float
    start: float = 0.0

    def __call__(self, t: float) -> float:
        if t <= self.start:
            return 0.0
        return self.amplitude * min(1.0, (t - self.start) / self.duration)

    def edges(self, duration: float) -> list[float]:
        return []


KINDS = {"sine": Sine, "square": Square, "multisine": Multisine, "step": Step, "ramp-in": RampIn}


@dataclass(frozen=True)
class Axis:
    terms: tuple = ()

    def __call__(self, t: float) -> float:
        return sum(w(t) for w in self.terms)

    def edges(self, duration: float) -> list[float]:
        return sorted({e for w in self.terms for e in w.edges(duration)})


@dataclass(frozen=True)
class Profile3:
    """A force vector of time: one ``Axis`` per world axis."""

    x: Axis = Axis()
    y: Axis = Axis()
    z: Axis = Axis()

    def __call__(self, t: float) -> tuple[float, float, float]:
        return (self.x(t), self.y(t), self.z(t))

    def edges(self, duration: float) -> list[float]:
        """Discontinuities in [0, duration]; t = 0 counts when the force jumps from rest."""
        out = set(self.x.edges(duration) + self.y.edges(duration) + self.z.edges(duration))
        if any(v != 0.0 for v in self(0.0)):
            out.add(0.0)
        return sorted(out)

    @property
    def is_zero(self) -> bool:
        return not (self.x.terms or self.y.terms or self.z.terms)
