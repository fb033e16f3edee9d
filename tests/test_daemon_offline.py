"""The issue's key acceptance: S1 through the bus (daemon + emulator, lockstep, `virtual`) gives the
offline report's Table 3 numbers with the same sensing — 14-bit staggered encoders, host decode,
Kalman velocity — within 1 % relative: the bus adds no error.

The lockstep harness is the HIL plugin's (``hil_daemon``, tools/hil): the emulator gets the encoder
offsets ``SENSING.offsets_rad``, the daemon the Kalman filter ``SENSING.velocity_filter(dt)``."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.metrics import table3
from estimator.sensing import Sensing
from firmware_sim.offline import run_scenario

SENSING = Sensing("encoder_kalman", encoder_bits=14)
KEYS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")


def through_the_bus(hil_daemon, scenario: int, observer: str) -> tuple[dict, dict]:
    run = hil_daemon(scenario, observer=observer, sensing=SENSING)
    scn = run.scenario
    n = int(round(scn.duration / scn.dt))
    summary, tel = run.summary, run.telemetry
    assert summary["cycles"] == n and summary["missed_frames"] == 0 and summary["stale_events"] == 0
    np.testing.assert_array_equal(tel["k"], np.arange(n))
    if run.truth is not None:
        np.testing.assert_allclose(run.truth["t"][:n], tel["t"], atol=1e-12)  # same samples, same order
    return tel, {"t": tel["t"], "F_true": run.F_true, "F_hat": tel["F_hat"], "scn": scn,
                 "exact": run.truth is not None}


@pytest.mark.parametrize("observer", ["momentum", "ndo"])
def test_s1_through_the_bus_gives_the_offline_table3_numbers(observer, hil_daemon) -> None:
    tel, bus = through_the_bus(hil_daemon, 1, observer)
    off = run_scenario(bus["scn"], observer, sensing=SENSING)
    scn = bus["scn"]
    edges = scn.force.edges(scn.duration)
    for edge_args in ((), (edges, scn.edge_window)):
        ours = table3(bus["t"], bus["F_true"], bus["F_hat"], *edge_args)
        ref = table3(off.t, off.F_true, off.F_hat, *edge_args)
        for k in KEYS:
            assert ours[k] == pytest.approx(ref[k], rel=0.01), (k, ours[k], ref[k])
        assert ours["samples"] == ref["samples"]
    # stronger than the 1 % the issue asks: the same numbers sample by sample (the truth from the
    # in-process emulator's record; with --hil-interface hub from the TRUTH frames, 1 mN)
    np.testing.assert_allclose(bus["F_true"], off.F_true, rtol=0, atol=1e-9 if bus["exact"] else 6e-4)
    np.testing.assert_allclose(bus["F_hat"], off.F_hat, rtol=0, atol=1e-6)
    np.testing.assert_allclose(tel["theta_dot"], off.theta_dot_hat, rtol=0, atol=1e-6)  # the Kalman rates
