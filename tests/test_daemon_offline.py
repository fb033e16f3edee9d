"""The issue's key acceptance: S1 through the bus (daemon + emulator, lockstep, `virtual`) gives the
offline report's Table 3 numbers with the same sensing — 14-bit staggered encoders, host decode,
Kalman velocity — within 1 % relative: the bus adds no error."""

from __future__ import annotations

import itertools

import can
import numpy as np
import pytest

from driver.config import parse_config
from driver.daemon import Daemon
from estimator.metrics import table3
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.emulator import Emulator
from tools.runner import run_scenario

_chan = itertools.count()
SENSING = Sensing("encoder_kalman", encoder_bits=14)
KEYS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")


def through_the_bus(scenario: int, observer: str) -> tuple[dict, dict]:
    scn = paper_scenarios()[scenario]
    n = int(round(scn.duration / scn.dt))
    name = f"offline-eq-{next(_chan)}"
    dev, host = can.Bus(interface="virtual", channel=name), can.Bus(interface="virtual", channel=name)
    # lockstep: the device waits for every command (a long timeout, so a slow CI cycle never
    # advances it alone); the same encoders as the offline sensing
    emu = Emulator(dev, scn, clock="lockstep", lockstep_timeout=30.0, encoder_bits=SENSING.encoder_bits,
                   encoder_offsets=SENSING.offsets_rad)
    cfg = parse_config({
        "scene": {"type": "profile", "scenario": scenario},  # its observer gains, no desired force
        "observer": {"kind": observer},
        "velocity": {"filter": "kalman"},  # q tuned for 14 bits, as Sensing's default
        "device": {"encoder_bits": SENSING.encoder_bits},
        "loop": {"stale_limit": 30.0, "frame_timeout": 30.0, "status_every": 0.0},  # lockstep: no timer
    })
    daemon = Daemon(host, cfg, status=None)
    try:
        emu.start()
        summary = daemon.run(n_cycles=n)
    finally:
        emu.stop()
        dev.shutdown()
        host.shutdown()
    tel = daemon.telemetry()
    truth = emu.truth()
    assert summary["cycles"] == n and summary["missed_frames"] == 0 and summary["stale_events"] == 0
    np.testing.assert_array_equal(tel["k"], np.arange(n))
    F_true = truth["F_user"][:n]
    np.testing.assert_allclose(truth["t"][:n], tel["t"], atol=1e-12)  # same samples, same order
    return tel, {"t": tel["t"], "F_true": F_true, "F_hat": tel["F_hat"], "scn": scn}


@pytest.mark.parametrize("observer", ["momentum", "ndo"])
def test_s1_through_the_bus_gives_the_offline_table3_numbers(observer) -> None:
    tel, bus = through_the_bus(1, observer)
    off = run_scenario(bus["scn"], observer, sensing=SENSING)
    scn = bus["scn"]
    edges = scn.force.edges(scn.duration)
    for edge_args in ((), (edges, scn.edge_window)):
        ours = table3(bus["t"], bus["F_true"], bus["F_hat"], *edge_args)
        ref = table3(off.t, off.F_true, off.F_hat, *edge_args)
        for k in KEYS:
            assert ours[k] == pytest.approx(ref[k], rel=0.01), (k, ours[k], ref[k])
        assert ours["samples"] == ref["samples"]
    # stronger than the 1 % the issue asks: the same numbers sample by sample
    np.testing.assert_allclose(bus["F_true"], off.F_true, rtol=0, atol=1e-9)
    np.testing.assert_allclose(bus["F_hat"], off.F_hat, rtol=0, atol=1e-6)
    np.testing.assert_allclose(tel["theta_dot"], off.theta_dot_hat, rtol=0, atol=1e-6)  # the Kalman rates
