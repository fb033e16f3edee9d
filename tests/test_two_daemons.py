"""One controller per device: a second daemon on the same device refuses to start with one line
naming the other sender and sends nothing, so the first keeps control and its numbers; a daemon
that sees another host's commands (or the node's conflict report) while it runs stops, brakes zero.
Lockstep, in-process (`virtual`) and over the hub with both daemons' CLIs as a user runs them."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from driver.client import CONFLICT_MIN, CommandConflictError
from driver.config import parse_config
from driver.daemon import Daemon
from driver.protocol import (
    FAULT_CONFLICT,
    BrakeCommand,
    BrakeStatus,
    NodeIds,
    encode_brake_cmd,
    encode_brake_status,
)
from estimator.mat3 import ZERO3
from estimator.sensing import Sensing
from firmware_sim.brake_node import CONFLICT_STALE, BrakeNode
from firmware_sim.offline import run_scenario
from tools.hil.daemon_run import daemon_config
from tools.hil.device import HilDevice, HilOptions

ROOT = Path(__file__).resolve().parents[1]
SENSING = Sensing("encoder_kalman", encoder_bits=14)
N = 1500


def _first(dev: HilDevice, observer: str = "momentum"):
    cfg = parse_config(daemon_config(dev.scenario, observer, lockstep=True, timeout=30.0))
    return Daemon(dev.host_bus, cfg, status=None), cfg


def _run_in_thread(daemon: Daemon, n: int) -> tuple[threading.Thread, dict]:
    out: dict = {}

    def go() -> None:
        try:
            out["summary"] = daemon.run(n_cycles=n)
        except BaseException as err:  # reported by the test
            out["error"] = err

    th = threading.Thread(target=go, daemon=True)
    th.start()
    return th, out


def _wait_cycles(daemon: Daemon, n: int, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while daemon.cycles < n:
        assert time.monotonic() < end, f"the first daemon ran only {daemon.cycles} cycles"
        time.sleep(0.01)


def _keeps_its_numbers(first: Daemon, scn) -> None:
    tel = first.telemetry()
    np.testing.assert_array_equal(tel["k"], np.arange(N))
    off = run_scenario(scn, "momentum", sensing=SENSING)  # what a solo run gives (test_hil_scenarios)
    np.testing.assert_allclose(tel["F_hat"], off.F_hat[:N], rtol=0, atol=1e-6)


def test_a_second_daemon_refuses_and_the_first_keeps_control_in_lockstep() -> None:
    chan = f"two-{os.getpid()}"
    dev = HilDevice(HilOptions(interface="virtual", channel=chan, timeout=30.0), 3, sensing=SENSING,
                    client=False)
    dev.open()
    first, cfg = _first(dev)
    dev.start()
    th, out = _run_in_thread(first, N)
    try:
        _wait_cycles(first, 200)
        second = Daemon(can.Bus(interface="virtual", channel=chan), cfg, status=None, owns_bus=True)
        with pytest.raises(CommandConflictError) as err:
            second.run(n_cycles=100)
        msg = str(err.value)
        assert "another host is commanding the device at node base 0x100" in msg
        assert "refusing to start" in msg
        assert "\n" not in msg and "0x100" in msg
        assert second.client.commands_sent == 0 and second.cycles == 0  # not even a zero command
        th.join(120)
    finally:
        dev.close()
    assert "error" not in out, out.get("error")
    assert out["summary"]["cycles"] == N
    b = dev.emulator.brake
    assert b.rejected_total == 0 and b.trips == 0 and b.accepted == N - 10 + first.client.zero_repeats
    _keeps_its_numbers(first, dev.scenario)


def _running(chan: str, scenario: int):
    """A lockstep device and the first daemon controlling it in a thread: (dev, daemon, thread, out)."""
    dev = HilDevice(HilOptions(interface="virtual", channel=chan, timeout=30.0), scenario, sensing=SENSING,
                    client=False)
    dev.open()
    daemon, _ = _first(dev)
    dev.start()
    th, out = _run_in_thread(daemon, 5 * N)
    return dev, daemon, th, out


def test_a_running_daemon_that_sees_another_sender_stops_with_the_brakes_at_zero() -> None:
    chan = f"rogue-{os.getpid()}"
    dev, daemon, th, out = _running(chan, 3)
    rogue = can.Bus(interface="virtual", channel=chan)
    try:
        _wait_cycles(daemon, 300)
        # another host's command, with a counter the node takes for stale (the daemon's stay accepted)
        c = [(daemon.client._cmd_counter + 128 + i) & 0xFF for i in range(3)]
        for ci in c:  # one stray frame is not evidence (DeviceClient.conflict); three are
            rogue.send(can.Message(arbitration_id=0x100, is_extended_id=False,
                                   data=encode_brake_cmd(BrakeCommand((0.3, 0.3, 0.3), ci))))
        th.join(60)
    finally:
        rogue.shutdown()
        dev.close()
    err = out.get("error")
    assert isinstance(err, CommandConflictError), out
    assert f"their counters: {c[0]}, {c[1]}, {c[2]}" in str(err) and "stopped, brakes at zero" in str(err)
    assert daemon.cycles < 5 * N and dev.final_setpoint == ZERO3


def test_the_node_s_conflict_report_stops_a_daemon_that_cannot_see_the_other_sender() -> None:
    chan = f"report-{os.getpid()}"
    dev, daemon, th, out = _running(chan, 1)
    node = can.Bus(interface="virtual", channel=chan)
    try:
        _wait_cycles(daemon, 300)
        # a run of them (one corrupted status, or a released burst, is not); the device's own status
        # every 10 samples may land inside a run and end it, as it would on a bus: then again
        for _ in range(5):
            for _ in range(CONFLICT_MIN):
                node.send(can.Message(arbitration_id=0x102, is_extended_id=False,
                                      data=encode_brake_status(BrakeStatus(ZERO3, FAULT_CONFLICT | 2, 0))))
            th.join(2)
            if not th.is_alive():
                break
        th.join(60)
    finally:
        node.shutdown()
        dev.close()
    assert isinstance(out.get("error"), CommandConflictError) and "FAULT_CONFLICT" in str(out["error"])


def test_the_brake_node_reports_two_interleaved_command_streams() -> None:
    ids = NodeIds()
    node = BrakeNode(ids, boot_samples=1)
    node.tick(1e-3)
    a, b = 10, 200  # two hosts' counters

    def send(counter: int) -> str:
        frame = encode_brake_cmd(BrakeCommand((0.1, 0.1, 0.1), counter & 0xFF))
        return node.handle_frame(ids.brake_cmd, frame)

    flagged = []
    for k in range(40):
        verdicts = (send(a + k), send(b + k))
        assert "ok" in verdicts  # one of them is accepted each sample
        node.tick(1e-3)
        flagged.append(node.status().faults & FAULT_CONFLICT != 0)
    assert not any(flagged[: CONFLICT_STALE - 1]) and all(flagged[CONFLICT_STALE:])
    # one host with a rare duplicate stays below the threshold
    single = BrakeNode(ids, boot_samples=1)
    single.tick(1e-3)
    for k in range(300):
        for _ in range(2 if k % 20 == 0 else 1):
            single.handle_frame(ids.brake_cmd, encode_brake_cmd(BrakeCommand(ZERO3, k & 0xFF)))
        single.tick(1e-3)
        assert not single.status().faults & FAULT_CONFLICT


def test_over_the_hub_the_second_haptics_daemon_refuses_with_one_line(tmp_path) -> None:
    """The second daemon as a user starts it (`haptics daemon`), the device `haptics sim --lockstep`
    in a third process; the first runs on until the second has given up, then a little longer."""
    dev = HilDevice(HilOptions(interface="hub", timeout=60.0), 3, sensing=SENSING, client=False)
    dev.open()
    first, _ = _first(dev)
    dev.start()
    th, out = _run_in_thread(first, 10**7)
    try:
        _wait_cycles(first, 200)
        p = subprocess.run([sys.executable, "-m", "tools.cli", "daemon", "--interface", "socketcand",
                            "--port", str(dev.hub.port), "--channel", dev.hub.channel, "--cycles", "100",
                            "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=120,
                           env={**os.environ, "PYTHONUNBUFFERED": "1"})
        _wait_cycles(first, first.cycles + 200)
        first.stop()
        th.join(60)
    finally:
        dev.close()
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 1 and len(err) == 1, p.stderr
    assert "another host is commanding the device at node base 0x100" in err[0] and "refusing" in err[0]
    assert "brakes at zero" not in p.stdout  # it never had them
    s = out["summary"]
    assert "error" not in out and s["stale_events"] == 0 and s["client"]["foreign_commands"] == 0
    m = re.search(r"rejected=(\d+) ignored=\d+  watchdog=\w+ trips=(\d+)", dev.process_output)
    assert m and m.groups() == ("0", "0"), dev.process_output  # the device never saw a second host
    tel = first.telemetry()
    n = len(tel["k"])
    np.testing.assert_array_equal(tel["k"], np.arange(n))
    off = run_scenario(dev.scenario.with_(duration=n * 1e-3), "momentum", sensing=SENSING)
    np.testing.assert_allclose(tel["F_hat"], off.F_hat, rtol=0, atol=1e-6)  # a solo run's numbers
