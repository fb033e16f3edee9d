"""What the conformance kit checks a device against: docs/protocol.md, read through the DBC.

The kit is a host-side tester of a device on a bus. It decodes and builds frames with cantools from
the DBC (the protocol's single source of truth), and computes the CRC with its own bitwise
CRC-8 SAE J1850 (the DBC's comment gives its parameters), so it shares no code with the driver's
codec or the emulator it also tests. The timing rules below are docs/protocol.md's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import can
import cantools

from driver.protocol import DBC_PATH

#: the brake node's command watchdog [samples of the 1 kHz ENCODER clock] (docs/protocol.md)
WATCHDOG_SAMPLES = 5
#: at least this many samples of the boot phase (ENC_Status bit 1; commands ignored)
MIN_BOOT_SAMPLES = 1
#: stale counters right after accepted ones, within this many samples, that a node reports as a conflict
CONFLICT_STALE, CONFLICT_WINDOW = 10, 100
#: a command's counter must be ahead of the last accepted one by 1..127 (mod 256)
FRESH = range(1, 128)
STATES = {0: "BOOT", 1: "OPERATIONAL", 2: "FAULT"}
WATCHDOG = {0: "OK", 1: "EXPIRED", 2: "WAITING"}
#: fault bits of BRAKE_STATUS
F_WATCHDOG, F_REJECTED, F_OVERCURRENT, F_CONFLICT = 1, 2, 4, 8
ENC_GLITCH, ENC_REBOOT = 1, 2
CURRENT_LSB = 1e-4  # [A] per bit of BRK_Current*


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850, bit by bit: polynomial 0x1D, initial 0xFF, no reflection, final XOR 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@dataclass(frozen=True)
class Protocol:
    """The DBC's frames for a device at node base ``base``."""

    base: int = 0x100

    @cached_property
    def db(self) -> cantools.database.Database:
        return cantools.database.load_file(str(DBC_PATH))

    def msg(self, name: str) -> cantools.database.Message:
        return self.db.get_message_by_name(name)

    def can_id(self, name: str) -> int:
        return self.msg(name).frame_id - 0x100 + self.base

    def period(self, name: str) -> int:
        """The DBC's cycle time [ms = samples]."""
        return int(self.msg(name).cycle_time)

    def name_of(self, can_id: int) -> str | None:
        off = can_id - self.base
        if not 0 <= off < 0x10:
            return None
        try:
            return self.db.get_message_by_frame_id(0x100 + off).name
        except KeyError:
            return None

    def decode(self, msg: can.Message) -> dict | None:
        """The frame's signals (raw numbers for the enumerated ones), or None if its length is wrong."""
        m = self.msg(self.name_of(msg.arbitration_id))
        if len(msg.data) != m.length:
            return None
        return m.decode(bytes(msg.data), decode_choices=False, scaling=True)

    def brake_cmd(self, currents: Sequence[float], counter: int, *, crc_ok: bool = True, dlc: int = 8,
                  raw: tuple[int, int, int] | None = None) -> can.Message:
        """A BRAKE_CMD frame; ``raw`` gives the current fields in bits (to go past the DBC's range)."""
        m = self.msg("BRAKE_CMD")
        if raw is None:
            data = bytearray(m.encode({"BRK_Current1": currents[0], "BRK_Current2": currents[1],
                                       "BRK_Current3": currents[2], "BRK_Counter": counter & 0xFF,
                                       "BRK_Checksum": 0}, strict=True))
        else:
            data = bytearray(b"".join(int(r).to_bytes(2, "little") for r in raw) + bytes((counter & 0xFF, 0)))
        data[7] = crc8_j1850(bytes(data[:7])) ^ (0 if crc_ok else 0x5A)
        return can.Message(arbitration_id=self.can_id("BRAKE_CMD"), is_extended_id=False,
                           data=bytes(data[:dlc]) if dlc <= 8 else bytes(data))
