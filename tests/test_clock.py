"""The emulator's real-time clock: compute from deadline − lead, release AT the deadline, spin then block."""

from __future__ import annotations

import time

import pytest

from firmware_sim.clock import LockstepClock, RealTimeClock


def test_wait_returns_lead_before_and_release_at_the_deadline() -> None:
    clk = RealTimeClock(1e-3, lead=400e-6)
    pc = time.perf_counter_ns
    clk.start()
    anchor = pc()
    for k in range(1, 30):
        clk.wait(lambda timeout: time.sleep(timeout) or False)
        woke = pc()
        deadline = clk._armed
        assert deadline is not None
        late = clk.release()
        out = pc()
        # never early: the computation may not start before deadline − lead, nor the frames leave
        # before the deadline (lower bounds: they cannot flake on a slow machine)
        assert woke >= deadline - 400_000
        assert out >= deadline and late >= 0.0
        if clk.stats.resyncs == 0:  # on the grid unless the machine stalled past the resync limit
            assert deadline - anchor == pytest.approx(k * 1_000_000, abs=2_000_000)
    assert clk.stats.cycles == 29


def test_spin_polls_without_blocking_before_it_computes() -> None:
    # a wide spin window (8 of 10 ms), so a slow wake-up cannot skip it
    clk = RealTimeClock(10e-3, lead=1e-3, spin=8e-3)
    timeouts: list[float] = []

    def poll(timeout: float) -> bool:
        timeouts.append(timeout)
        if timeout > 0:
            time.sleep(timeout)
        return False

    clk.start()
    clk.wait(poll)
    clk.release()
    assert 0.0 in timeouts  # the spin window polls with zero timeout
    blocking = [t for t in timeouts if t > 0]
    assert blocking and max(blocking) <= 10e-3 - 1e-3 - 8e-3 + 1e-6  # blocks only before the window


def test_release_without_wait_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="without wait"):
        RealTimeClock().release()


@pytest.mark.parametrize("kw, key", [({"lead": 1e-3}, "lead"), ({"lead": -1e-6}, "lead"),
                                     ({"lead": 4e-4, "spin": 7e-4}, "spin"), ({"spin": -1.0}, "spin")])
def test_bad_timing_is_refused(kw: dict, key: str) -> None:
    with pytest.raises(ValueError, match=key):
        RealTimeClock(1e-3, **kw)


def test_lockstep_release_is_immediate() -> None:
    clk = LockstepClock(timeout=0.0)
    clk.wait(lambda t: True)
    assert clk.release() == 0.0


def test_the_default_lead_fits_fast_clocks() -> None:
    # 0.4 ms at 1 kHz; a 2.5 kHz scenario (0.4 ms period) still gets a clock, with 0.4 periods
    assert RealTimeClock(1e-3)._lead_ns == 400_000
    assert RealTimeClock(4e-4)._lead_ns == 160_000
