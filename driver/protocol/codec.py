"""Hot-path codec for the passive-haptics CAN protocol (``passive_haptics.dbc`` is the spec).

Every frame is classical CAN with an 11-bit ID, all signals little-endian, packed with precompiled
``struct.Struct`` objects. ``tests/test_protocol_codec.py`` proves this module equal to cantools + the
DBC on thousands of random payloads, in both directions.

IDs (offset from the node base ``B``, default 0x100; ``B`` a multiple of 0x10 so devices can share a bus):

======================  ======  ===  ======  ====================================================
frame                   ID      DLC  rate    payload (byte offsets)
======================  ======  ===  ======  ====================================================
BRAKE_CMD               B+0x0   8    1 kHz   0-5 three uint16 currents (0.1 mA/bit, 0..2 A),
                                             6 counter, 7 CRC-8 SAE J1850 over bytes 0..6
ENCODER                 B+0x1   8    1 kHz   0-5 three int16 angles (1/65536 rev/bit), 6 counter,
                                             7 status bits (ENC_STATUS_*)
BRAKE_STATUS            B+0x2   8    100 Hz  0-5 three int16 measured currents (0.1 mA/bit),
                                             6 fault bits (FAULT_*), 7 watchdog state (WATCHDOG_*)
HEARTBEAT_ENC           B+0x8   6    10 Hz   0 state (NODE_*), 1-3 firmware major/minor/patch,
HEARTBEAT_BRAKE         B+0x9   6    10 Hz   4-5 uint16 rejected-frame count (saturating)
TRUTH (simulator only)  B+0xF   7    debug   0-5 three int16 forces x/y/z (1 mN/bit, ±32.767 N),
                                             6 counter (of the ENCODER sample it belongs to)
======================  ======  ===  ======  ====================================================

Encoder angles are always sent in units of 1/65536 revolution whatever the encoder resolution, so the
DBC can give radians: a 14-bit encoder (the default) sends multiples of 4, a 16-bit one uses every LSB.
Use :func:`rad_to_counts` / :func:`counts_to_rad` to convert.

The checksum is CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, no reflection, final XOR 0xFF
(check value of b"123456789" is 0x4B).

Encoders raise :class:`FrameError` ("range") for values that do not fit the wire format; decoders raise
it for a wrong DLC ("dlc"), a bad checksum ("checksum") or a value outside the DBC range ("range").
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

# --- constants ---------------------------------------------------------------------------------

NODE_BOOT, NODE_OPERATIONAL, NODE_FAULT = 0, 1, 2
FAULT_WATCHDOG, FAULT_REJECTED, FAULT_OVERCURRENT, FAULT_CONFLICT = 1, 2, 4, 8
ENC_STATUS_OK, ENC_STATUS_GLITCH, ENC_STATUS_REBOOT = 0, 1, 2
WATCHDOG_OK, WATCHDOG_EXPIRED, WATCHDOG_WAITING = 0, 1, 2

WIRE_COUNTS_PER_REV = 65536
RAD_PER_COUNT = 2.0 * math.pi / WIRE_COUNTS_PER_REV
WIRE_BITS = 16  # the wire unit is 1/65536 rev: encoders of up to 16 bits/rev fit
CURRENT_LSB = 0.0001  # A per bit (the DBC factor; keep the literal so results match cantools bit for bit)
CURRENT_CMD_MAX = 2.0  # A, DBC maximum of BRK_Current*
FORCE_LSB = 0.001  # N per bit
_CURRENT_CMD_MAX_RAW = 20000

# ID offsets from the node base
OFF_BRAKE_CMD, OFF_ENCODER, OFF_BRAKE_STATUS = 0x0, 0x1, 0x2
OFF_HEARTBEAT_ENCODER, OFF_HEARTBEAT_BRAKE, OFF_TRUTH = 0x8, 0x9, 0xF

DLC_BRAKE_CMD = DLC_ENCODER = DLC_BRAKE_STATUS = 8
DLC_HEARTBEAT = 6
DLC_TRUTH = 7


class FrameError(ValueError):
    """A frame (or a value to encode) that does not fit the protocol; ``reason`` says why."""

    REASONS = ("dlc", "checksum", "range", "id")

    def __init__(self, reason: str, message: str) -> None:
        if reason not in self.REASONS:
            raise ValueError(f"unknown FrameError reason {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason = reason


@dataclass(frozen=True)
class NodeIds:
    """CAN IDs of one device; ``base`` (a multiple of 0x10) lets two devices share a bus."""

    base: int = 0x100

    def __post_init__(self) -> None:
        if not isinstance(self.base, int) or not 0 <= self.base <= 0x7F0 or self.base % 0x10:
            raise ValueError(f"node base must be a multiple of 0x10 in 0x000..0x7F0, got {self.base!r}")

    @property
    def brake_cmd(self) -> int:
        return self.base + OFF_BRAKE_CMD

    @property
    def encoder(self) -> int:
        return self.base + OFF_ENCODER

    @property
    def brake_status(self) -> int:
        return self.base + OFF_BRAKE_STATUS

    @property
    def heartbeat_encoder(self) -> int:
        return self.base + OFF_HEARTBEAT_ENCODER

    @property
    def heartbeat_brake(self) -> int:
        return self.base + OFF_HEARTBEAT_BRAKE

    @property
    def truth(self) -> int:
        return self.base + OFF_TRUTH

    def names(self) -> dict[int, str]:
        """ID -> DBC message name for this device."""
        return {
            self.brake_cmd: "BRAKE_CMD",
            self.encoder: "ENCODER",
            self.brake_status: "BRAKE_STATUS",
            self.heartbeat_encoder: "HEARTBEAT_ENC",
            self.heartbeat_brake: "HEARTBEAT_BRAKE",
            self.truth: "TRUTH",
        }

    def to_default(self, can_id: int) -> int:
        """Map one of this device's IDs to the default-base ID the DBC uses (others unchanged)."""
        if self.base <= can_id < self.base + 0x10:
            return can_id - self.base + 0x100
        return can_id


# --- frame contents ----------------------------------------------------------------------------


class EncoderSample(NamedTuple):
    counts: tuple[int, int, int]  # 1/65536 rev per count, signed
    counter: int
    status: int


class BrakeCommand(NamedTuple):
    currents: tuple[float, float, float]  # A
    counter: int


class BrakeStatus(NamedTuple):
    currents: tuple[float, float, float]  # A, measured
    faults: int
    watchdog: int


class Heartbeat(NamedTuple):
    state: int
    fw: tuple[int, int, int]
    rejected: int


class Truth(NamedTuple):
    force: tuple[float, float, float]  # N
    counter: int


# --- CRC-8 SAE J1850 -----------------------------------------------------------------------------


def _crc8_table() -> bytes:
    table = bytearray(256)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[i] = c
    return bytes(table)


_CRC_TABLE = _crc8_table()


def crc8_j1850(data: bytes | bytearray | memoryview) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF)."""
    crc = 0xFF
    table = _CRC_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc ^ 0xFF


# --- helpers ----------------------------------------------------------------------------------


def rad_to_counts(theta: float, bits: int = 14) -> int:
    """Quantise an angle to a ``bits``-per-revolution encoder and express it in wire counts.

    The angle wraps to [-pi, pi); the low ``16 - bits`` bits of the result are zero.
    """
    if not 1 <= bits <= 16:
        raise ValueError(f"encoder resolution must be 1..16 bits per revolution, got {bits}")
    q = math.floor(theta / (2.0 * math.pi) * (1 << bits) + 0.5)
    return ((q << (16 - bits)) + 32768) % 65536 - 32768


def counts_to_rad(counts: int) -> float:
    return counts * RAD_PER_COUNT


def decode_wire(counts: int, bits: int) -> float:
    """One signed wire value of a ``bits``-per-revolution encoder → angle [rad], half-count corrected.

    The encoder node floors (register q = ⌊(θ + offset)/LSB⌋), so q·LSB lies in
    (θ + offset − LSB, θ + offset]; adding half a count back centres the error in (−LSB/2, LSB/2]
    (zero mean) instead of a −LSB/2 bias. This is the host's decode, the same in the offline runner."""
    if not 1 <= bits <= WIRE_BITS:
        raise ValueError(f"wire decode: encoder resolution must be 1..{WIRE_BITS} bits, got {bits!r}")
    return counts * RAD_PER_COUNT + math.pi / (1 << bits)


def decode_angles(counts: tuple[int, int, int], bits: int) -> tuple[float, float, float]:
    """The three wire values of one ENCODER frame → joint angles [rad] (half-count corrected)."""
    return (decode_wire(counts[0], bits), decode_wire(counts[1], bits), decode_wire(counts[2], bits))


def counter_is_fresh(last: int | None, new: int) -> bool:
    """True if the 8-bit counter ``new`` is ahead of ``last`` by 1..127 (mod 256); None = first frame."""
    if last is None:
        return True
    return 1 <= ((new - last) & 0xFF) <= 127


def _check_dlc(data: bytes, dlc: int, name: str) -> None:
    if len(data) != dlc:
        raise FrameError("dlc", f"{name} needs {dlc} data bytes, got {len(data)}")


# --- codecs -------------------------------------------------------------------------------------

_ENC = struct.Struct("<3hBB")
_CMD = struct.Struct("<3HBB")
_CMD7 = struct.Struct("<3HB")
_STATUS = struct.Struct("<3hBB")
_HB = struct.Struct("<4BH")
_TRUTH = struct.Struct("<3hB")

_PACK_ERRORS = (struct.error, ValueError, OverflowError, TypeError)


def encode_encoder(s: EncoderSample) -> bytes:
    c = s.counts
    try:
        return _ENC.pack(c[0], c[1], c[2], s.counter, s.status)
    except _PACK_ERRORS as e:
        raise FrameError("range", f"ENCODER value out of range: {s!r} ({e})") from None


def decode_encoder(data: bytes) -> EncoderSample:
    _check_dlc(data, DLC_ENCODER, "ENCODER")
    a, b, c, counter, status = _ENC.unpack(data)
    return EncoderSample((a, b, c), counter, status)


def _current_raw(i: float, lo: int, hi: int, name: str) -> int:
    try:
        raw = round(i / CURRENT_LSB)  # divide like cantools so both round the same way
    except (ValueError, OverflowError, TypeError):
        raise FrameError("range", f"{name} current {i!r} is not a finite number") from None
    if not lo <= raw <= hi:
        raise FrameError("range", f"{name} current {i!r} A outside {lo * CURRENT_LSB}..{hi * CURRENT_LSB} A")
    return raw


def encode_brake_cmd(c: BrakeCommand) -> bytes:
    """Pack a brake command and append its CRC-8 (currents 0..2 A, else FrameError)."""
    cur = c.currents
    hi = _CURRENT_CMD_MAX_RAW
    raw = (_current_raw(cur[0], 0, hi, "BRAKE_CMD"), _current_raw(cur[1], 0, hi, "BRAKE_CMD"),
           _current_raw(cur[2], 0, hi, "BRAKE_CMD"))
    try:
        head = _CMD7.pack(raw[0], raw[1], raw[2], c.counter)
    except _PACK_ERRORS as e:
        raise FrameError("range", f"BRAKE_CMD counter {c.counter!r} out of range ({e})") from None
    return head + bytes((crc8_j1850(head),))


def decode_brake_cmd(data: bytes) -> BrakeCommand:
    """Unpack and validate a brake command (DLC, checksum, current range)."""
    _check_dlc(data, DLC_BRAKE_CMD, "BRAKE_CMD")
    a, b, c, counter, crc = _CMD.unpack(data)
    if crc8_j1850(data[:7]) != crc:
        raise FrameError("checksum", f"BRAKE_CMD checksum 0x{crc:02X} != 0x{crc8_j1850(data[:7]):02X}")
    if a > _CURRENT_CMD_MAX_RAW or b > _CURRENT_CMD_MAX_RAW or c > _CURRENT_CMD_MAX_RAW:
        raise FrameError("range", f"BRAKE_CMD current above {CURRENT_CMD_MAX} A: raw {(a, b, c)}")
    lsb = CURRENT_LSB
    return BrakeCommand((a * lsb, b * lsb, c * lsb), counter)


def encode_brake_status(s: BrakeStatus) -> bytes:
    cur = s.currents
    raw = tuple(_current_raw(i, -32768, 32767, "BRAKE_STATUS") for i in cur)
    try:
        return _STATUS.pack(raw[0], raw[1], raw[2], s.faults, s.watchdog)
    except _PACK_ERRORS as e:
        raise FrameError("range", f"BRAKE_STATUS value out of range: {s!r} ({e})") from None


def decode_brake_status(data: bytes) -> BrakeStatus:
    _check_dlc(data, DLC_BRAKE_STATUS, "BRAKE_STATUS")
    a, b, c, faults, wd = _STATUS.unpack(data)
    lsb = CURRENT_LSB
    return BrakeStatus((a * lsb, b * lsb, c * lsb), faults, wd)


def encode_heartbeat(h: Heartbeat) -> bytes:
    """Pack a heartbeat; the rejected count saturates at 65535."""
    if h.state not in (NODE_BOOT, NODE_OPERATIONAL, NODE_FAULT):
        raise FrameError("range", f"HEARTBEAT state {h.state!r} is not NODE_BOOT/OPERATIONAL/FAULT")
    try:
        return _HB.pack(h.state, h.fw[0], h.fw[1], h.fw[2], min(max(h.rejected, 0), 0xFFFF))
    except _PACK_ERRORS as e:
        raise FrameError("range", f"HEARTBEAT value out of range: {h!r} ({e})") from None


def decode_heartbeat(data: bytes) -> Heartbeat:
    _check_dlc(data, DLC_HEARTBEAT, "HEARTBEAT")
    state, ma, mi, pa, rejected = _HB.unpack(data)
    if state > NODE_FAULT:
        raise FrameError("range", f"HEARTBEAT state {state} unknown")
    return Heartbeat(state, (ma, mi, pa), rejected)


def _force_raw(f: float) -> int:
    try:
        raw = round(f / FORCE_LSB)
    except (ValueError, OverflowError, TypeError):
        raise FrameError("range", f"TRUTH force {f!r} is not a finite number") from None
    if not -32768 <= raw <= 32767:
        raise FrameError("range", f"TRUTH force {f!r} N outside ±32.767 N")
    return raw


def encode_truth(t: Truth) -> bytes:
    f = t.force
    x, y, z = _force_raw(f[0]), _force_raw(f[1]), _force_raw(f[2])
    try:
        return _TRUTH.pack(x, y, z, t.counter)
    except _PACK_ERRORS as e:
        raise FrameError("range", f"TRUTH counter {t.counter!r} out of range ({e})") from None


def decode_truth(data: bytes) -> Truth:
    _check_dlc(data, DLC_TRUTH, "TRUTH")
    x, y, z, counter = _TRUTH.unpack(data)
    lsb = FORCE_LSB
    return Truth((x * lsb, y * lsb, z * lsb), counter)
