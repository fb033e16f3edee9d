"""The tester's end of the bus: one sample at a time, on the device's own clock.

Time is counted in ENCODER frames received (``Link.s``: the tester's sample number). Every other
frame of the device is filed under the number of the last ENCODER frame before it (``Frame.after``):
a node's frames of sample k follow ENCODER k+1 on a single-controller device (the encoder node
sends first, docs/protocol.md), and the rules allow one sample of slack for nodes on their own
timers. Nothing here depends on the wall clock, so the same checks hold in lockstep, in real time
and inside a slow emulated guest.

A :class:`Target` says how the device gets from one sample to the next: an in-process lockstep
emulator the tester drives itself (exact and fast), ``haptics sim --lockstep`` in another process
(a sample per command, or per its lockstep timeout when the tester stays silent), or any device in
real time (it advances on its own).
"""

from __future__ import annotations

import bisect
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol as TypingProtocol

import can

from tools.conformance.spec import Protocol

#: [s] an answer later than this after its ENCODER frame (half the watchdog) counts as late
LATE = 0.0025


class ConformanceError(RuntimeError):
    """The device stopped answering (no ENCODER frame in time): no rule can be checked further."""


class Target(TypingProtocol):
    name: str
    #: [s] to wait for the next ENCODER frame after a sample without a command (lockstep timeouts)
    sample_timeout: float

    def start(self) -> None: ...

    def advance(self, answered: bool) -> None: ...

    def reboot(self) -> str | None:
        """Power-cycle the device's nodes now; None if done, else why it cannot be."""
        ...

    def close(self) -> None: ...


@dataclass
class Frame:
    after: int  # the tester's number of the last ENCODER frame before this one
    name: str  # the DBC's message name
    msg: can.Message
    signals: dict | None  # None: its length is not the DBC's


@dataclass
class Link:
    bus: can.BusABC
    target: Target
    proto: Protocol = field(default_factory=Protocol)
    timeout: float = 30.0  # [s] for the next ENCODER frame after a command
    frames: list[Frame] = field(default_factory=list)
    s: int = -1  # ENCODER frames received so far − 1
    counter: int | None = None  # the last ENCODER frame's counter
    enc_status: int = 0
    _cmd_counter: int = 0
    sent: list[tuple[int, can.Message]] = field(default_factory=list)  # (s it answered, frame)
    _by_name: dict[str, list[Frame]] = field(default_factory=dict)  # the frames by name, in order
    #: samples the tester answered later than LATE after their ENCODER frame reached the bus, and how
    #: late [s] (a real-time device's watchdog trips on a slow tester: a failure may be the tester's)
    late: dict[int, float] = field(default_factory=dict)
    _enc_stamp: float = 0.0

    def _keep(self, f: Frame) -> None:
        self.frames.append(f)
        self._by_name.setdefault(f.name, []).append(f)

    def _recv_until_encoder(self, timeout: float) -> None:
        enc = self.proto.can_id("ENCODER")
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            msg = self.bus.recv(max(left, 0.0)) if left > 0 else None
            if msg is None:
                raise ConformanceError(f"no ENCODER frame (0x{enc:03X}) from the device within {timeout:g} s "
                                       f"after tester sample {self.s}")
            if msg.is_extended_id or msg.is_error_frame:
                continue
            name = self.proto.name_of(msg.arbitration_id)
            if name is None or name == "BRAKE_CMD":
                continue  # another device, or the tester's own commands seen back
            sig = self.proto.decode(msg)
            if name == "ENCODER":
                self.s += 1
                self._enc_stamp = msg.timestamp
                if sig is not None:
                    self.counter, self.enc_status = int(sig["ENC_Counter"]), int(sig["ENC_Status"])
            self._keep(Frame(self.s, name, msg, sig))
            if name == "ENCODER":
                return

    def first(self) -> None:
        """Start the device and wait for its first ENCODER frame."""
        self.target.start()
        self._recv_until_encoder(self.timeout)

    def next_counter(self) -> int:
        c = self._cmd_counter
        self._cmd_counter = (c + 1) & 0xFF
        return c

    def command(self, currents: Sequence[float] = (0.0, 0.0, 0.0), **kw: object) -> can.Message:
        """A valid BRAKE_CMD with the next counter (``counter=`` to choose it)."""
        c = kw.pop("counter", None)
        return self.proto.brake_cmd(currents, self.next_counter() if c is None else c, **kw)

    def step(self, *frames: can.Message) -> None:
        """Answer the current sample with ``frames`` (none: stay silent) and wait for the next one."""
        lag = time.time() - self._enc_stamp  # the transports stamp frames on the wall clock
        if frames and lag > LATE:
            self.late[self.s] = lag
        for f in frames:
            self.bus.send(f)
            self.sent.append((self.s, f))
        self.target.advance(bool(frames))
        self._recv_until_encoder(self.timeout if frames else self.target.sample_timeout + self.timeout)

    def run(self, n: int, currents: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """``n`` samples, each answered with one valid command."""
        for _ in range(n):
            self.step(self.command(currents))

    # ------------------------------------------------------------------ what was received
    def of(self, name: str, since: int = -1, until: int | None = None) -> list[Frame]:
        """The frames called ``name`` filed under samples ``since``..``until``, in order."""
        got = self._by_name.get(name, [])
        i = bisect.bisect_left(got, since, key=lambda f: f.after)  # the rules ask every sample: no scans
        j = len(got) if until is None else bisect.bisect_right(got, until, key=lambda f: f.after)
        return got[i:j]

    def drain(self, wait: float = 0.2) -> None:
        """Frames already on their way after the last sample (the last tick's)."""
        end = time.monotonic() + wait
        while (left := end - time.monotonic()) > 0:
            msg = self.bus.recv(left)
            if msg is None:
                return
            name = self.proto.name_of(msg.arbitration_id)
            if name is not None and name != "BRAKE_CMD" and not msg.is_extended_id:
                self._keep(Frame(self.s, name, msg, self.proto.decode(msg)))
