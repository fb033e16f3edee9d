"""Emulated joint-encoder node: quantises the plant's true θ at 1 kHz and sends ENCODER frames.

Quantisation (one absolute encoder per joint, ``bits`` per revolution, default params.encoder_bits)::

    q_i = floor((θ_i + offset_i) / (2π) · 2^bits) mod 2^bits

``floor``, not round: like a real encoder the count only changes when θ crosses a grid line, so the
decoded angle q·2π/2^bits lies in (θ + offset − LSB, θ + offset] — a mean bias of −LSB/2 that the host
does not correct (it is below the estimator's noise). ``offset_i`` [rad] is a
fixed mounting offset the host does not know; sub-LSB offsets (see :func:`staggered_offsets`) keep
the three joints' count grids from being aligned, so a symmetric motion does not stay artificially
symmetric after quantisation.

On the wire q is sent in 1/65536 revolution, signed, wrapped to [−π, π) (the protocol's unit, so
the DBC can state radians): ``wire = ((q << (16 − bits)) + 32768) mod 65536 − 32768``.

Node life cycle: (re)boot → one BOOT heartbeat at once, ``boot_samples`` samples flagged
ENC_STATUS_REBOOT (≥ 1), then OPERATIONAL (announced at once); heartbeats every ``hb_every`` samples and
on every state change. FAULT (plant left the workspace) stops the samples; heartbeats go on.
"""

from __future__ import annotations

import math

from driver.protocol import (
    ENC_STATUS_GLITCH,
    ENC_STATUS_OK,
    ENC_STATUS_REBOOT,
    NODE_BOOT,
    NODE_FAULT,
    NODE_OPERATIONAL,
    EncoderSample,
    Heartbeat,
    NodeIds,
    encode_encoder,
    encode_heartbeat,
)

from .faults import FaultInjector

FW_VERSION = (0, 1, 0)
Frame = tuple[int, bytes]  # (arbitration id, data)


def staggered_offsets(bits: int) -> tuple[float, float, float]:
    """Offsets of 0, 1/3 and 2/3 LSB [rad]: three count grids that never line up."""
    lsb = 2.0 * math.pi / (1 << bits)
    return (0.0, lsb / 3.0, 2.0 * lsb / 3.0)


def quantise(theta: float, bits: int, offset: float = 0.0) -> int:
    """Encoder register value in [0, 2^bits) (see the module docstring)."""
    return math.floor((theta + offset) / (2.0 * math.pi) * (1 << bits)) % (1 << bits)


def to_wire(q: int, bits: int) -> int:
    """Register value → signed wire counts (1/65536 rev)."""
    return ((q << (16 - bits)) + 32768) % 65536 - 32768


class EncoderNode:
    """ENCODER frames with an 8-bit wrapping counter; heartbeats (boot → operational)."""

    def __init__(self, ids: NodeIds | None = None, bits: int = 14,
                 offsets: tuple[float, float, float] = (0.0, 0.0, 0.0), boot_samples: int = 10,
                 hb_every: int = 100, fw: tuple[int, int, int] = FW_VERSION) -> None:
        if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 16:
            raise ValueError(f"encoder resolution must be an integer 1..16 bits/rev, got {bits!r}")
        if len(offsets) != 3:
            raise ValueError(f"encoder offsets: expected 3 angles [rad], got {offsets!r}")
        if boot_samples < 1 or hb_every < 1:
            raise ValueError("boot_samples and hb_every must be ≥ 1")
        self.ids = ids or NodeIds()
        self.bits = bits
        self.offsets = tuple(float(o) for o in offsets)
        self.boot_samples = int(boot_samples)
        self.hb_every = int(hb_every)
        self.fw = fw
        self.reboots = -1
        self.reboot()

    def reboot(self) -> None:
        """Power-cycle: counter and sample count restart, state BOOT (the heartbeat goes out next)."""
        self.counter = 0
        self.n = 0  # samples since boot
        self.state = NODE_BOOT
        self.reboots += 1
        self._announce = True

    def fault(self) -> None:
        if self.state != NODE_FAULT:
            self.state = NODE_FAULT
            self._announce = True

    def counts(self, theta: tuple[float, float, float]) -> tuple[int, int, int]:
        b, o = self.bits, self.offsets
        return (quantise(theta[0], b, o[0]), quantise(theta[1], b, o[1]), quantise(theta[2], b, o[2]))

    def heartbeat(self) -> Frame:
        return self.ids.heartbeat_encoder, encode_heartbeat(Heartbeat(self.state, self.fw, 0))

    def tick(self, theta: tuple[float, float, float] | None,
             faults: FaultInjector | None = None) -> tuple[list[Frame], int | None]:
        """One 1 kHz sample of θ (None: no sample, e.g. in FAULT).

        ``faults`` may glitch the register values (and, if so configured, set the glitch bit).
        Returns (frames to send, the counter of the ENCODER frame or None).
        """
        out: list[Frame] = []
        if self.state == NODE_BOOT and self.n >= self.boot_samples:
            self.state = NODE_OPERATIONAL
            self._announce = True
        announced = self._announce
        if announced:  # a state change goes ahead of the sample it applies to
            out.append(self.heartbeat())
            self._announce = False
        counter = None
        if theta is not None and self.state != NODE_FAULT:
            q = self.counts(theta)
            status = ENC_STATUS_OK if self.state == NODE_OPERATIONAL else ENC_STATUS_REBOOT
            if faults is not None:
                q, hit = faults.glitch(q)
                if hit:
                    q = (q[0] % (1 << self.bits), q[1] % (1 << self.bits), q[2] % (1 << self.bits))
                    if faults.cfg.glitch.flagged:
                        status |= ENC_STATUS_GLITCH
            b = self.bits
            wire = (to_wire(q[0], b), to_wire(q[1], b), to_wire(q[2], b))
            counter = self.counter
            out.append((self.ids.encoder, encode_encoder(EncoderSample(wire, counter, status))))
            self.counter = (counter + 1) & 0xFF
        # the periodic heartbeat after it: the host's loop is clocked by the ENCODER frame, and a
        # frame ahead of it made every 100th sample ~0.1 ms late at the host (bench loop)
        if not announced and self.n % self.hb_every == 0:
            out.append(self.heartbeat())
        self.n += 1
        return out, counter
