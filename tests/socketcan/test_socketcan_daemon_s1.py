"""On a real SocketCAN channel: S1 through the bus (daemon + emulator, lockstep) reproduces the offline
runner's numbers with the same sensing (14-bit staggered encoders, host decode, Kalman velocity).

The offline run (tools.runner.run_scenario) has no bus at all, so agreement sample by sample shows
that the kernel's CAN stack, python-can's socketcan backend and the wire codec add nothing.
"""

from __future__ import annotations

import numpy as np
import pytest

from driver.config import parse_config
from driver.daemon import Daemon
from driver.protocol import NodeIds
from estimator.metrics import table3
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.emulator import Emulator
from tools.runner import run_scenario

pytestmark = pytest.mark.socketcan

IDS = NodeIds(0x300)  # away from the default base (a developer's `haptics sim` on vcan0)
SENSING = Sensing("encoder_kalman", encoder_bits=14)
KEYS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")
SLOW = 60.0  # s; lockstep waits are never expected to expire, even inside the emulated guest


def test_s1_through_socketcan_gives_the_offline_numbers(socketcan_bus) -> None:
    scn = paper_scenarios()[1]
    n = int(round(scn.duration / scn.dt))
    dev = socketcan_bus(can_filters=[{"can_id": IDS.brake_cmd, "can_mask": 0x7FF}])
    host = socketcan_bus(can_filters=[{"can_id": IDS.base, "can_mask": 0x7F0}])
    emu = Emulator(dev, scn, ids=IDS, clock="lockstep", lockstep_timeout=SLOW,
                   encoder_bits=SENSING.encoder_bits, encoder_offsets=SENSING.offsets_rad)
    cfg = parse_config({
        "scene": {"type": "profile", "scenario": 1},  # S1's observer gains, no desired force
        "observer": {"kind": "momentum"},
        "velocity": {"filter": "kalman"},  # q tuned for 14 bits, as Sensing's default
        "device": {"node_base": IDS.base, "encoder_bits": SENSING.encoder_bits, "heartbeat_timeout": SLOW},
        "loop": {"stale_limit": SLOW, "frame_timeout": SLOW, "status_every": 0.0},  # lockstep: no timer
    })
    daemon = Daemon(host, cfg, status=None)
    try:
        emu.start()
        summary = daemon.run(n_cycles=n)
    finally:
        emu.stop()
    assert emu.thread_error is None and emu.error is None
    assert summary["cycles"] == n and summary["missed_frames"] == 0 and summary["stale_events"] == 0
    assert emu.clock.stats.timeouts == 0  # every sample was paced by a command that crossed vcan
    tel, truth = daemon.telemetry(), emu.truth()
    np.testing.assert_array_equal(tel["k"], np.arange(n))
    np.testing.assert_allclose(truth["t"][:n], tel["t"], atol=1e-12)
    F_true, F_hat = truth["F_user"][:n], tel["F_hat"]

    off = run_scenario(scn, "momentum", sensing=SENSING)
    edges = scn.force.edges(scn.duration)
    for edge_args in ((), (edges, scn.edge_window)):
        ours = table3(tel["t"], F_true, F_hat, *edge_args)
        ref = table3(off.t, off.F_true, off.F_hat, *edge_args)
        for key in KEYS:
            assert ours[key] == pytest.approx(ref[key], rel=0.01), (key, ours[key], ref[key])
        assert ours["samples"] == ref["samples"]
    # stronger than the 1 % of the acceptance: the same estimate sample by sample
    np.testing.assert_allclose(F_true, off.F_true, rtol=0, atol=1e-9)
    np.testing.assert_allclose(F_hat, off.F_hat, rtol=0, atol=1e-6)
    np.testing.assert_allclose(tel["theta_dot"], off.theta_dot_hat, rtol=0, atol=1e-6)
