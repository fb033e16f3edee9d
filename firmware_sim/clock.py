"""The emulator's sample clocks: real-time (wall-clock deadlines) and lockstep (host-paced).

Both expose ``wait(poll)``: block until the next sample may be computed, calling ``poll(timeout)``
meanwhile. ``poll`` receives and handles bus frames for at most ``timeout`` seconds and returns True
when a host brake command arrived. The real-time clock ignores the return value; the lockstep clock
returns as soon as it is True (or when its timeout has passed).

Real-time follows ecosystem-notes §6: absolute deadlines on a ``perf_counter_ns`` grid (no drift),
sleep (here: a blocking bus receive) until ``deadline − spin``, then busy-wait the rest. A loop that
falls more than ``resync_after`` periods behind re-anchors the grid instead of bursting to catch up.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

Poll = Callable[[float], bool]


@dataclass
class ClockStats:
    cycles: int = 0
    late_over_100us: int = 0
    late_over_500us: int = 0
    max_late_s: float = 0.0
    resyncs: int = 0
    timeouts: int = 0  # lockstep: samples advanced by the timeout, not by a host command

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class RealTimeClock:
    """1/period Hz on absolute wall-clock deadlines (hybrid sleep + spin)."""

    name = "realtime"

    def __init__(self, period: float = 1e-3, spin: float = 200e-6, resync_after: int = 5) -> None:
        if not period > 0:
            raise ValueError(f"clock period must be > 0 s, got {period!r}")
        if not 0 <= spin < period:
            raise ValueError(f"spin time must be in [0, period), got {spin!r}")
        self.period = float(period)
        self._period_ns = int(round(period * 1e9))
        self._spin_ns = int(round(spin * 1e9))
        self._resync_ns = int(resync_after) * self._period_ns
        self._next: int | None = None
        self.stats = ClockStats()

    def start(self) -> None:
        """Anchor the grid: the first ``wait`` returns one period from now."""
        self._next = time.perf_counter_ns() + self._period_ns

    def wait(self, poll: Poll) -> float:
        """Block until the next deadline; returns the lateness [s] (≥ 0)."""
        if self._next is None:
            self.start()
        deadline = self._next
        pc = time.perf_counter_ns
        while True:
            left = deadline - self._spin_ns - pc()
            if left <= 0:
                break
            poll(left * 1e-9)
        while pc() < deadline:
            pass
        now = pc()
        late = now - deadline
        st = self.stats
        st.cycles += 1
        if late > 100_000:
            st.late_over_100us += 1
            if late > 500_000:
                st.late_over_500us += 1
        st.max_late_s = max(st.max_late_s, late * 1e-9)
        if late > self._resync_ns:
            st.resyncs += 1
            self._next = now + self._period_ns
        else:
            self._next = deadline + self._period_ns
        return late * 1e-9


class LockstepClock:
    """One sample per host command; ``timeout`` [s] of wall time without one advances anyway.

    ``timeout = 0`` never waits: it only drains frames already received (for single-threaded tests).
    """

    name = "lockstep"

    def __init__(self, timeout: float = 0.1) -> None:
        if not timeout >= 0:
            raise ValueError(f"lockstep timeout must be ≥ 0 s, got {timeout!r}")
        self.timeout = float(timeout)
        self.stats = ClockStats()

    def start(self) -> None:
        pass

    def wait(self, poll: Poll) -> float:
        """Return once a command arrived (True from ``poll``) or the timeout passed; returns 0."""
        self.stats.cycles += 1
        end = time.perf_counter() + self.timeout
        while True:
            left = end - time.perf_counter()
            if poll(max(left, 0.0)):
                return 0.0
            if left <= 0:
                self.stats.timeouts += 1
                return 0.0


Clock = RealTimeClock | LockstepClock


def make_clock(kind: str, period: float = 1e-3, lockstep_timeout: float = 0.1) -> Clock:
    """``"realtime"`` or ``"lockstep"``."""
    if kind == "realtime":
        return RealTimeClock(period)
    if kind == "lockstep":
        return LockstepClock(lockstep_timeout)
    raise ValueError(f"unknown clock {kind!r}: expected 'realtime' or 'lockstep'")
