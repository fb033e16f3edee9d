"""On a real SocketCAN channel: S1 through the bus (the daemon + the emulator in lockstep, through the
HIL kit's ``hil_daemon`` fixture on the socketcan transport) reproduces the offline runner's numbers
with the same sensing (14-bit staggered encoders, host decode, Kalman velocity).

The offline run (firmware_sim.offline.run_scenario) has no bus at all, so agreement sample by sample shows
that the kernel's CAN stack, python-can's socketcan backend and the wire codec add nothing. (S1 is
free motion: the brake node's boot phase and the 0.1 mA current steps do not matter.)
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator.metrics import table3
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.offline import run_scenario

pytestmark = pytest.mark.socketcan

SENSING = Sensing("encoder_kalman", encoder_bits=14)
KEYS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")
BASE = 0x300  # away from the default base (a developer's `haptics sim` on vcan0)


def test_s1_through_socketcan_gives_the_offline_numbers(hil_options, hil_daemon) -> None:
    assert hil_options.interface == "socketcan"
    scn = paper_scenarios()[1]
    n = int(round(scn.duration / scn.dt))
    run = hil_daemon(1, observer="momentum", sensing=SENSING, node_base=BASE)
    s = run.summary
    assert s["cycles"] == n and s["missed_frames"] == 0 and s["stale_events"] == 0
    assert run.device_stats["clock_stats"]["timeouts"] == 0  # every sample paced by a command over vcan
    assert run.device_stats["error"] is None and run.final_setpoint == (0.0, 0.0, 0.0)
    np.testing.assert_array_equal(run.telemetry["k"], np.arange(n))
    np.testing.assert_allclose(run.truth["t"][:n], run.t, atol=1e-12)  # same samples, same order

    off = run_scenario(scn, "momentum", sensing=SENSING)
    edges = scn.force.edges(scn.duration)
    for edge_args in ((), (edges, scn.edge_window)):
        ours = table3(run.t, run.F_true, run.F_hat, *edge_args)
        ref = table3(off.t, off.F_true, off.F_hat, *edge_args)
        for key in KEYS:
            assert ours[key] == pytest.approx(ref[key], rel=0.01), (key, ours[key], ref[key])
        assert ours["samples"] == ref["samples"]
    # stronger than the 1 % of the acceptance: the same estimate sample by sample
    np.testing.assert_allclose(run.F_true, off.F_true, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.F_hat, off.F_hat, rtol=0, atol=1e-6)
    np.testing.assert_allclose(run.telemetry["theta_dot"], off.theta_dot_hat, rtol=0, atol=1e-6)
