"""The emulator's sample clocks: real-time (wall-clock deadlines) and lockstep (host-paced).

Both expose ``wait(poll)``: block until the next sample may be computed, calling ``poll(timeout)``
meanwhile, and ``release()``: return when the computed sample's frames may go out. ``poll``
receives and handles bus frames for at most ``timeout`` seconds and returns True when a host brake
command arrived. The real-time clock ignores the return value; the lockstep clock returns as soon
as it is True (or when its timeout has passed), and its ``release`` is immediate.

Real-time (docs/realtime.md): absolute deadlines on a ``perf_counter_ns`` grid (no drift),
sleep (here: a blocking bus receive) until ``deadline − lead``, then the emulator computes the
sample and ``release`` busy-waits the rest, so the frames leave AT the deadline whatever the
computation cost: a real encoder node latches and sends on its hardware timer, and the host's
period jitter must measure the link, not our plant integrator. Commands arriving in the last
``lead`` before a deadline count for the next sample (the brake node latches at deadline − lead).
A loop that falls more than ``resync_after`` periods behind re-anchors the grid instead of
bursting to catch up.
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
    """1/period Hz on absolute wall-clock deadlines (hybrid sleep + spin).

    ``lead``: the sample is computed from ``deadline − lead`` and released at the deadline
    (default min(0.4 ms, 0.4 · period)).
    ``spin``: for the last ``spin`` s before ``deadline − lead`` poll with zero timeout instead of
    blocking (a blocked process on these VMs wakes up to ~0.4 ms late, ~1 % of the time).
    The grid anchors at the first ``wait``: its sample is released one period after ``start``."""

    name = "realtime"

    def __init__(self, period: float = 1e-3, lead: float | None = None, spin: float = 0.0,
                 resync_after: int = 5) -> None:
        if not period > 0:
            raise ValueError(f"clock period must be > 0 s, got {period!r}")
        if lead is None:  # 0.4 ms at 1 kHz (the plant step's p99 is ~0.2 ms), less for faster clocks
            lead = min(400e-6, 0.4 * period)
        if not 0 <= lead < period:
            raise ValueError(f"lead time must be in [0, period), got {lead!r}")
        self.period = float(period)
        self._period_ns = int(round(period * 1e9))
        self._lead_ns = int(round(lead * 1e9))
        if not 0 <= spin <= period - lead:
            raise ValueError(f"spin time must be in [0, period − lead], got {spin!r}")
        self._spin_ns = int(round(spin * 1e9))
        self._resync_ns = int(resync_after) * self._period_ns
        self._next: int | None = None
        self._armed: int | None = None  # the deadline wait() returned for, until release()
        self.stats = ClockStats()

    def start(self) -> None:
        """Anchor the grid: the first ``wait`` returns one period from now."""
        self._next = time.perf_counter_ns() + self._period_ns

    def wait(self, poll: Poll) -> None:
        """Block (polling) until ``lead`` before the next deadline: time to compute the sample."""
        if self._next is None:
            self.start()
        deadline = self._next
        pc = time.perf_counter_ns
        spin = self._spin_ns
        while True:
            left = deadline - self._lead_ns - pc()
            if left <= 0:
                break
            poll(0.0 if left <= spin else (left - spin) * 1e-9)
        self._armed = deadline

    def release(self) -> float:
        """Busy-wait to the deadline ``wait`` armed (the frames go out then); returns the lateness [s]."""
        deadline = self._armed
        if deadline is None:
            raise RuntimeError("release() without wait()")
        self._armed = None
        pc = time.perf_counter_ns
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

    def wait(self, poll: Poll) -> None:
        """Return once a command arrived (True from ``poll``) or the timeout passed."""
        self.stats.cycles += 1
        end = time.perf_counter() + self.timeout
        while True:
            left = end - time.perf_counter()
            if poll(max(left, 0.0)):
                return
            if left <= 0:
                self.stats.timeouts += 1
                return

    def release(self) -> float:
        """The host paces the clock: frames go out as soon as they are computed."""
        return 0.0


Clock = RealTimeClock | LockstepClock


def make_clock(kind: str, period: float = 1e-3, lockstep_timeout: float = 0.1) -> Clock:
    """``"realtime"`` or ``"lockstep"``."""
    if kind == "realtime":
        return RealTimeClock(period)
    if kind == "lockstep":
        return LockstepClock(lockstep_timeout)
    raise ValueError(f"unknown clock {kind!r}: expected 'realtime' or 'lockstep'")
