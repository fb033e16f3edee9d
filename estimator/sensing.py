"""How the host senses the joints: the sensing configuration and the host-side encoder decode.

Kinds:

* ``"ideal"`` — true θ and θ̇ at 1 kHz, as in the paper;
* ``"encoder_kalman"`` — the encoder node's counts (``encoder_bits`` per revolution, per-joint
  mounting offsets the host does not know), decoded to radians by :func:`decode_angles`, and θ̇
  from :class:`estimator.kalman.KalmanVelocity`; no true velocity anywhere on the host side.

(Room for a model-based estimator later: add its kind to :data:`KINDS`.)

Decode. The encoder node (``firmware_sim/encoder_node.py``) *floors*: register
q = ⌊(θ + offset)/LSB⌋ mod 2^bits, so q·LSB lies in (θ + offset − LSB, θ + offset]. The host adds
half a count back, θ̂ = q·LSB + LSB/2, which centres the error in (−LSB/2, LSB/2] (zero mean)
instead of a −LSB/2 bias. On the wire q travels in 1/65536 rev (``driver.protocol.decode_angles``
decodes an ENCODER frame; this module knows no bus). Resolutions above the wire's 16 bits exist
only offline, as "noise-free" checks, decoded from the register value (:func:`decode_register`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .kalman import KalmanVelocity, lsb, tuned_q
from .mat3 import Vec3

KINDS = ("ideal", "encoder_kalman")
#: sub-count mounting offsets [counts] of the three joints: grids at 0, 1/3, 2/3 of a count never line up
STAGGERED = (0.0, 1.0 / 3.0, 2.0 / 3.0)



def decode_register(q: int, bits: int) -> float:
    """Register value q in [0, 2^bits) → angle [rad] in [−π, π), half-count corrected."""
    if not 0 <= q < (1 << bits):
        raise ValueError(f"encoder register value {q!r} outside [0, 2^{bits})")
    return math.fmod((q + 0.5) * lsb(bits) + math.pi, 2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Sensing:
    """Sensing configuration (immutable; hashable, so usable as a cache key)."""

    kind: str = "ideal"
    encoder_bits: int = 14  # counts per revolution = 2^encoder_bits
    q: float | None = None  # Kalman process-noise density [rad²/s³]; None: tuned_q(encoder_bits)
    offsets_counts: Vec3 = STAGGERED  # per-joint mounting offsets [counts], unknown to the host
    p0_rate: float = 1.0  # initial rate variance of the filter [(rad/s)²]

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"sensing kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        b = self.encoder_bits
        if isinstance(b, bool) or not isinstance(b, int) or not 4 <= b <= 24:
            raise ValueError(f"sensing encoder_bits must be an integer 4..24, got {b!r}")
        if self.q is not None and not (isinstance(self.q, int | float) and self.q > 0):
            raise ValueError(f"sensing q must be a number > 0 [rad²/s³] (or None), got {self.q!r}")
        off = tuple(self.offsets_counts)
        if len(off) != 3 or not all(isinstance(o, int | float) and math.isfinite(o) for o in off):
            raise ValueError(f"sensing offsets_counts: expected 3 finite numbers [counts], got {off!r}")
        object.__setattr__(self, "offsets_counts", tuple(float(o) for o in off))

    @property
    def ideal(self) -> bool:
        return self.kind == "ideal"

    @property
    def q_effective(self) -> float:
        return tuned_q(self.encoder_bits) if self.q is None else float(self.q)

    @property
    def offsets_rad(self) -> Vec3:
        """Mounting offsets [rad], as the encoder node / emulator take them."""
        d = lsb(self.encoder_bits)
        o = self.offsets_counts
        return (o[0] * d, o[1] * d, o[2] * d)

    def velocity_filter(self, dt: float) -> KalmanVelocity | None:
        """The host's velocity filter for this sensing (None: ideal, θ̇ is measured)."""
        if self.ideal:
            return None
        return KalmanVelocity(dt, self.encoder_bits, self.q_effective, p0_rate=self.p0_rate)

    def label(self) -> str:
        return self.kind

    @classmethod
    def from_dict(cls, d: dict[str, Any], key: str = "sensing") -> Sensing:
        """From a TOML table; errors name the key."""
        allowed = {"kind", "encoder_bits", "q", "offsets_counts", "p0_rate"}
        bad = set(d) - allowed
        if bad:
            raise ValueError(f"unknown key '{key}.{sorted(bad)[0]}': expected one of "
                             f"{', '.join(sorted(allowed))}")
        try:
            return cls(**d)
        except (TypeError, ValueError) as err:
            raise ValueError(f"key '{key}': {err}") from None

