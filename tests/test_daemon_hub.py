"""Daemon (this process) + emulator (`haptics sim --lockstep`, another process) over the hub."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from driver.config import parse_config
from driver.daemon import Daemon
from driver.hub import Hub
from driver.transport import open_bus

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def test_lockstep_over_the_hub_with_the_emulator_in_another_process() -> None:
    n = 1500
    hub = Hub(port=0).start()
    sim = None
    try:
        cfg = parse_config({"scene": {"type": "profile", "scenario": 3},
                            "loop": {"stale_limit": 20.0, "frame_timeout": 20.0, "status_every": 0.0},
                            "device": {"heartbeat_timeout": 30.0}})
        # the daemon joins first: the device's first frames go to whoever is on the bus
        daemon = Daemon(open_bus(interface="socketcand", port=hub.port), cfg, status=None, owns_bus=True)
        sim = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "sim", "--port", str(hub.port), "--scenario", "3", "--truth",
             "--lockstep", "--lockstep-timeout", "20", "--status-every", "0"],
            cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        s = daemon.run(n_cycles=n)
        sim.terminate()
        out, _ = sim.communicate(timeout=20)
    finally:
        if sim is not None and sim.poll() is None:
            sim.kill()
        hub.stop()
    assert sim.returncode == 0, out
    tel = daemon.telemetry()
    # lockstep: not a frame lost or repeated, whatever the two processes' scheduling did
    assert s["cycles"] == n and s["missed_frames"] == 0 and s["stale_frames"] == 0 and s["stale_events"] == 0
    np.testing.assert_array_equal(tel["k"], np.arange(n))
    np.testing.assert_array_equal(tel["counter"], np.arange(n) % 256)
    assert not np.isnan(tel["F_true"]).any()  # every sample's TRUTH frame found its row
    # S3's operator: a ±0.4 N square wave on z only (no hand impedance)
    np.testing.assert_allclose(np.abs(tel["F_true"][:, 2]), 0.4, atol=1e-3)
    np.testing.assert_allclose(tel["F_true"][:, :2], 0.0, atol=1e-3)
    # the device's own account: every command after its boot accepted, the last ones zero
    m = re.search(r"cmd ok=(\d+) rejected=(\d+) ignored=(\d+)", out)
    assert m, out
    ok, rejected, ignored = map(int, m.groups())
    assert rejected == 0 and ignored == 10 and ok == n - 10 + daemon.client.zero_repeats
