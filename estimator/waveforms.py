"""Force waveforms of time: the operator profiles and desired forces of the scenarios.

Each waveform is a pure function of t [s] returning a force [N]. An axis is a sum of waveforms.
Square waves and steps are discontinuous; ``edges(duration)`` lists those instants, so metrics
can treat the samples right after an edge separately. At an edge the value is the one *after*
the jump (t ≥ edge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._jit import njit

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


# compiled form: one row per term (axis, kind, amplitude, frequency, phase, offset, t0, duration)
_SINE, _SQUARE, _STEP, _RAMP = 0, 1, 2, 3


def _rows(axis: int, w) -> list[tuple]:
    if isinstance(w, Sine):
        return [(axis, _SINE, w.amplitude, w.frequency, w.phase, w.offset, 0.0, 0.0)]
    if isinstance(w, Square):
        return [(axis, _SQUARE, w.amplitude, w.frequency, w.phase, w.offset, 0.0, 0.0)]
    if isinstance(w, Multisine):
        ph = w.phases or (0.0,) * len(w.amplitudes)
        return [(axis, _SINE, a, f, p, 0.0, 0.0, 0.0)
                for a, f, p in zip(w.amplitudes, w.frequencies, ph, strict=True)]
    if isinstance(w, Step):
        return [(axis, _STEP, w.amplitude, 0.0, 0.0, 0.0, w.time, 0.0)]
    if isinstance(w, RampIn):
        return [(axis, _RAMP, w.amplitude, 0.0, 0.0, 0.0, w.start, w.duration)]
    raise TypeError(f"unknown waveform {w!r}")


@njit
def _eval_table(T: np.ndarray, t: float) -> tuple:
    out = [0.0, 0.0, 0.0]
    for r in range(T.shape[0]):
        ax, kind, a = int(T[r, 0]), int(T[r, 1]), T[r, 2]
        if kind == _SINE:
            v = T[r, 5] + a * math.sin(2.0 * math.pi * T[r, 3] * t + T[r, 4])
        elif kind == _SQUARE:
            u = (T[r, 3] * t + T[r, 4] / (2.0 * math.pi) + _EPS) % 1.0
            v = T[r, 5] + (a if u < 0.5 else -a)
        elif kind == _STEP:
            v = a if t + _EPS >= T[r, 6] else 0.0
        else:
            v = 0.0 if t <= T[r, 6] else a * min(1.0, (t - T[r, 6]) / T[r, 7])
        out[ax] += v
    return (out[0], out[1], out[2])


@dataclass(frozen=True)
class Profile3:
    """A force vector of time: one ``Axis`` per world axis (evaluated by a compiled kernel)."""

    x: Axis = Axis()
    y: Axis = Axis()
    z: Axis = Axis()
    _table: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rows = [r for i, ax in enumerate((self.x, self.y, self.z)) for w in ax.terms for r in _rows(i, w)]
        object.__setattr__(self, "_table", np.array(rows, dtype=float).reshape(-1, 8))

    def __call__(self, t: float) -> tuple[float, float, float]:
        return _eval_table(self._table, t)

    def edges(self, duration: float) -> list[float]:
        """Discontinuities in [0, duration]; t = 0 counts when the force jumps from rest."""
        out = set(self.x.edges(duration) + self.y.edges(duration) + self.z.edges(duration))
        if any(v != 0.0 for v in self(0.0)):
            out.add(0.0)
        return sorted(out)

    @property
    def is_zero(self) -> bool:
        return not (self.x.terms or self.y.terms or self.z.terms)
