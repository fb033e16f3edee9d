"""`haptics daemon` as a subprocess: SIGTERM/SIGINT → exit 0, zero current on the bus, files complete."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import free_port

from driver.bus.hub import Hub
from driver.bus.transport import open_bus
from driver.protocol import NodeIds, decode_brake_cmd
from driver.telemetry import load
from firmware_sim.emulator import Emulator

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
IDS = NodeIds()


class Lines(threading.Thread):
    """Collects a subprocess's stdout lines without blocking the test."""

    def __init__(self, stream) -> None:
        super().__init__(daemon=True)
        self.stream, self.lines = stream, []

    def run(self) -> None:
        for line in self.stream:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text: str, count: int = 1, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while sum(text in x for x in self.lines) < count:
            if time.monotonic() > end:
                raise AssertionError(f"no {count}× {text!r} within {timeout} s:\n" + "\n".join(self.lines))
            time.sleep(0.02)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_zeroes_the_brakes_flushes_everything_and_exits_0(tmp_path, sig) -> None:
    cfg = tmp_path / "d.toml"
    # jkf: the signals, not auto's cost (which does not fit a slow machine's 1 kHz budget yet: issue 23)
    cfg.write_text('[scene]\ntype = "profile"\nscenario = 3\n[observer]\nkind = "jkf"\n'
                   '[loop]\nstatus_every = 0.3\nstale_limit = 0.2\n')
    tel, log, stats = tmp_path / "tel.npz", tmp_path / "bus.blf", tmp_path / "stats.json"
    hub = Hub(port=0).start()
    dev_bus = open_bus(interface="socketcand", port=hub.port)
    emu = Emulator(dev_bus, 3, clock="realtime", truth_frames=True)
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "daemon", "--port", str(hub.port), "--config", str(cfg),
         "--telemetry", str(tel), "--log-can", str(log), "--stats-json", str(stats),
         "--app-port", str(free_port())],
        cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = Lines(proc.stdout)
    out.start()
    try:
        out.wait_for("haptics daemon: socketcand")  # connected, warmed up
        emu.start()
        out.wait_for(" running ", count=3)  # status lines while controlling
        proc.send_signal(sig)
        rc = proc.wait(timeout=30)
        out.join(5)
        time.sleep(0.05)  # the last frames through the hub
        emu.stop()
    finally:
        if proc.poll() is None:
            proc.kill()
        emu.stop()
        dev_bus.shutdown()
        hub.stop()
    text = "\n".join(out.lines)
    assert rc == 0, text
    assert "brakes at zero current" in text and "compute [µs]" in text  # the full table at exit
    # the brake node's last accepted command is zero current (sent after the signal)
    assert emu.brake.setpoint == (0.0, 0.0, 0.0), (emu.brake.counters(), emu.stats(), text)
    summary = json.loads(stats.read_text())
    data = load(tel)
    assert summary["cycles"] > 100 and len(data["t"]) == summary["cycles"] == summary["telemetry_rows"]
    assert not np.isnan(data["F_hat"]).any()
    np.testing.assert_array_equal(np.diff(data["k"]) >= 1, True)
    # the CAN log is complete: closed properly, and it holds the final zero commands
    frames = list(can.LogReader(str(log)))
    cmds = [decode_brake_cmd(bytes(m.data)) for m in frames if m.arbitration_id == IDS.brake_cmd]
    assert len(cmds) >= summary["cycles"]
    assert all(c.currents == (0.0, 0.0, 0.0) for c in cmds[-3:])
    assert any(max(c.currents) > 0 for c in cmds)  # it did control before
    assert sum(m.arbitration_id == IDS.encoder for m in frames) >= summary["cycles"]


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            out.update(int(c) for c in f.read().split())
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG and /proc are Linux's")
def test_a_daemon_killed_outright_takes_its_recorder_with_it(tmp_path) -> None:
    """SIGKILL gives the daemon no chance to stop its --log-can recorder: the recorder must not run
    on as an orphan (it did, holding the bus and the file, until the machine was rebooted)."""
    log = tmp_path / "bus.blf"
    hub = Hub(port=0).start()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "daemon", "--port", str(hub.port), "--log-can", str(log),
         "--app-port", "0", "--status-every", "0"],
        cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = Lines(proc.stdout)
    out.start()
    try:
        out.wait_for("haptics daemon: socketcand", timeout=60)  # the recorder is up before this line
        kids = _children(proc.pid)
        assert kids, "the daemon has no recorder process"
        proc.kill()
        proc.wait(timeout=10)
        end = time.monotonic() + 15
        while any(_alive(k) for k in kids) and time.monotonic() < end:
            time.sleep(0.05)
        assert not any(_alive(k) for k in kids), f"the recorder outlived its daemon: {kids}"
        assert log.exists() and log.stat().st_size > 0  # it closed its file on the SIGTERM it got
    finally:
        if proc.poll() is None:
            proc.kill()
        hub.stop()
