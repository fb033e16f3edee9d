"""The emulator as a Lawicel (slcan) USB-CAN adapter on a pty, like a CANable on real hardware.

:class:`SlcanPtyBus` is a ``can.BusABC`` for the *device* side: the emulator sends and receives on it
as on any bus, and the host opens the pty slave with python-can's stock ``slcan`` interface::

    can.Bus(interface="slcan", channel=bus.path, sleep_after_open=0)

What the adapter understands (each command ends with ``\\r``; ``\\r`` = OK, ``\\a`` = error), covering
what python-can 4.x's ``slcan`` interface sends:

``O`` open, ``L`` open listen-only, ``C`` close; ``S0``–``S8`` bitrate and ``sXXYY`` BTR (only while
closed); an empty command (python-can writes one for "no FD data rate") → OK; ``V`` → ``V1013``,
``v`` → ``v0100``, ``N`` → ``N`` + serial, ``F`` → ``F00`` (no error flags), ``Z0``/``Z1`` time
stamps, ``M``/``m`` acceptance filter → OK (ignored); ``tIIIL…``/``TIIIIIIIIL…``/``rIIIL``/
``RIIIIIIIIL`` transmit (only while open, not listen-only) → ``z\\r``/``Z\\r`` as Lawicel adapters
answer; CAN FD frames (``d``/``D``/``b``/``B``, ``Y``) → error, this is a classical CAN device.

Frames the device sends reach the host only while the channel is open (a closed adapter drops bus
traffic). Writes to the pty are non-blocking: if the host stops reading, frames beyond a 64 KiB
buffer are dropped and counted (``overflows``) instead of stalling the 1 kHz loop.
The slave is put into raw mode right after ``openpty`` (a fresh pty echoes and maps CR→LF).
"""

from __future__ import annotations

import errno
import os
import select
import time
import tty
from collections import deque
from pathlib import Path

import can

_OK, _ERR = b"\r", b"\a"
_MAX_OUT = 64 * 1024
_MAX_LINE = 64  # longest valid command is T + 8 + 1 + 16 = 26 chars


class SlcanPtyBus(can.BusABC):
    """Device side of an emulated slcan adapter; ``path`` is the pty slave the host opens."""

    def __init__(self, link: str | os.PathLike | None = None, serial_number: str = "EMU1",
                 **kwargs: object) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # before anyone writes: no echo, no CR→LF
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.link: Path | None = None
        if link is not None:  # a stable name for scripts, like /dev/serial/by-id
            self.link = Path(link)
            if self.link.is_symlink():
                self.link.unlink()
            self.link.symlink_to(self.path)
        self.serial_number = serial_number
        self.is_open = False
        self.listen_only = False
        self.bitrate_code: str | None = None
        self.overflows = 0
        self.errors = 0  # malformed or refused commands
        self._in = bytearray()
        self._out = bytearray()
        self._frames: deque[can.Message] = deque()
        self.channel_info = f"slcan pty {self.path}"
        super().__init__(channel=self.path, **kwargs)

    # ------------------------------------------------------------------ BusABC
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.is_open:
            return  # a closed adapter does not forward bus traffic
        if len(self._out) > _MAX_OUT:
            self.overflows += 1
            return
        self._out += encode_frame(msg)
        self._flush()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._frames:
                return self._frames.popleft(), False
            self._flush()
            left = None if end is None else max(0.0, end - time.monotonic())
            wlist = [self._master] if self._out else []
            r, _, _ = select.select([self._master], wlist, [], left)
            if r:
                self._read()
            elif end is not None and time.monotonic() >= end:
                return None, False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()

    # ------------------------------------------------------------------ the adapter
    def _read(self) -> None:
        try:
            chunk = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError as err:  # EIO: no process has the slave open (we keep ours, so rare)
            if err.errno == errno.EIO:
                return
            raise
        buf = self._in
        buf += chunk
        while True:
            i = buf.find(b"\r")
            if i < 0:
                if len(buf) > _MAX_LINE:  # garbage without a terminator: resynchronise
                    buf.clear()
                    self.errors += 1
                return
            line = bytes(buf[:i])
            del buf[:i + 1]
            self._reply(self._command(line.decode("ascii", "replace").lstrip("\n")))

    def _reply(self, data: bytes) -> None:
        self._out += data
        self._flush()

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self._master, self._out)
            except BlockingIOError:
                return
            except OSError as err:
                if err.errno == errno.EIO:
                    return
                raise
            del self._out[:n]

    def _command(self, cmd: str) -> bytes:
        """One Lawicel command (without its \\r) → the adapter's answer."""
        if not cmd:
            return _OK
        c = cmd[0]
        if c in "tTrR":
            if not self.is_open or self.listen_only:
                return self._error()
            msg = decode_frame(cmd)
            if msg is None:
                return self._error()
            msg.timestamp = time.time()
            self._frames.append(msg)
            return b"z\r" if c in "tr" else b"Z\r"
        if c == "O" or c == "L":
            if self.is_open and self.listen_only != (c == "L"):
                return self._error()  # close first to change mode
            # opening an open channel again is OK: python-can sends O twice when it sets a bitrate
            self.is_open, self.listen_only = True, c == "L"
            return _OK
        if c == "C":
            self.is_open = self.listen_only = False
            return _OK
        if c == "S":
            if self.is_open or len(cmd) != 2 or cmd[1] not in "012345678":
                return self._error()
            self.bitrate_code = cmd
            return _OK
        if c == "s":
            if self.is_open or len(cmd) != 5 or not _is_hex(cmd[1:]):
                return self._error()
            self.bitrate_code = cmd
            return _OK
        if c == "V":
            return b"V1013\r"
        if c == "v":
            return b"v0100\r"
        if c == "N":
            return f"N{self.serial_number}\r".encode()
        if c == "F":
            return b"F00\r"
        if c in "ZMm":
            return _OK
        return self._error()

    def _error(self) -> bytes:
        self.errors += 1
        return _ERR


def _is_hex(s: str) -> bool:
    return bool(s) and all(ch in "0123456789abcdefABCDEF" for ch in s)


def encode_frame(msg: can.Message) -> bytes:
    """Lawicel text of a classical CAN frame, with its \\r."""
    if msg.is_extended_id:
        head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
    else:
        head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
    body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return (head + body + "\r").encode("ascii")


def decode_frame(cmd: str) -> can.Message | None:
    """Parse ``t``/``T``/``r``/``R`` (no \\r); None if malformed."""
    ext = cmd[0] in "TR"
    remote = cmd[0] in "rR"
    n_id = 8 if ext else 3
    if len(cmd) < 2 + n_id or not _is_hex(cmd[1:1 + n_id]) or not cmd[1 + n_id].isdigit():
        return None
    can_id = int(cmd[1:1 + n_id], 16)
    dlc = int(cmd[1 + n_id])
    if dlc > 8 or can_id > (0x1FFFFFFF if ext else 0x7FF):
        return None
    data_hex = cmd[2 + n_id:]
    if remote:
        if data_hex:
            return None
        data = b""
    else:
        if len(data_hex) != 2 * dlc or (data_hex and not _is_hex(data_hex)):
            return None
        data = bytes.fromhex(data_hex)
    return can.Message(arbitration_id=can_id, is_extended_id=ext, is_remote_frame=remote, dlc=dlc,
                       data=data)
