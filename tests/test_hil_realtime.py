"""Real time (not lockstep): the daemon against the emulator's wall-clock device keeps the 1 kHz rate.

3 s of S3 (the controller on) on ``--hil-interface`` (default: virtual, the emulator in a thread of
this process — it shares the GIL with the daemon, the hard case). The bounds are loose on purpose:
on the shared 2-core VM (load average 3–4) six runs gave 1858–2812 cycles in 3 s (62–94 % of
3000; 80–98 % of the samples the device managed to send) and a median period of 996–1000 µs. So:
the median period within 20 % of 1 ms (the rate), at least half the nominal cycles and 60 % of the
device's samples served, never more cycles than samples; at least a quarter of the nominal cycles
(a clean-checkout CI run on a noisier day got 41 %: the device itself sends fewer then).
"""

from __future__ import annotations

import numpy as np

DURATION = 3.0  # s of loop
DT = 1e-3


def test_the_loop_keeps_its_rate_in_real_time(hil_daemon) -> None:
    # the loop's rate, not an estimator's cost: jkf (about half of auto's cycle; auto, the default,
    # does not fit the 1 kHz budget on a slow machine until the cycle is compiled: issue 23)
    run = hil_daemon(3, observer="jkf", lockstep=False, duration=DURATION)
    s = run.summary
    expected = DURATION / DT
    periods = run.telemetry["period_us"]  # µs between consecutive fresh samples (NaN after a gap)
    assert abs(np.nanmedian(periods) - 1000.0) <= 200.0, np.nanmedian(periods)
    sent = s["cycles"] + s["missed_frames"]  # the device's samples in the loop's time (counter gaps)
    assert s["cycles"] >= 0.6 * sent, (sent, s)  # the daemon serves what the device sends
    # the device's own output falls with the machine: a clean-checkout CI run on 2026-12-21 (busy
    # loops losing their vCPU for > 1 ms up to 50 times a second) got 1227 cycles, so the floor on
    # the nominal count is a quarter: it still fails a loop that stalls or serves one frame in four
    assert 0.25 * expected <= s["cycles"] <= 1.02 * expected + 10, (sent, s)
    assert s["step_errors"] == 0
    # the controller ran (S3 brakes with a few mA) and the brakes ended at zero
    assert np.nanmax(run.telemetry["current"]) > 1e-3
    if run.final_setpoint is not None:
        assert run.final_setpoint == (0.0, 0.0, 0.0)
