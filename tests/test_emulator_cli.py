"""`haptics sim` as a separate process: over an slcan pty and over the socketcand hub; clean signals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import can
import pytest

from driver.bus.hub import Hub
from driver.protocol import BrakeCommand, NodeIds, decode_encoder, decode_truth, encode_brake_cmd
from tools.cli import main

IDS = NodeIds()
HAPTICS = [sys.executable, "-m", "tools.cli"]


def start_sim(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([*HAPTICS, "sim", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def read_until(proc: subprocess.Popen, marker: str, timeout: float = 30.0) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        if marker in line:
            return line
    proc.kill()
    raise AssertionError(f"`haptics sim` never printed {marker!r}; stderr: {proc.stderr.read()}")


def finish(proc: subprocess.Popen, sig: int) -> tuple[int, str, str]:
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    return proc.returncode, out, err


def test_sim_over_slcan_pty_then_sigint() -> None:
    proc = start_sim("--slcan", "--lockstep", "--lockstep-timeout", "5", "--status-every", "0.3")
    line = read_until(proc, "connect with")
    path = line.split("--channel")[1].strip()
    host = can.Bus(interface="slcan", channel=path, sleep_after_open=0, bitrate=1_000_000)
    try:
        counters = []
        for i in range(40):
            host.send(can.Message(arbitration_id=IDS.brake_cmd, is_extended_id=False,
                                  data=encode_brake_cmd(BrakeCommand((0.1, 0.1, 0.1), i))))
            end = time.monotonic() + 5
            while time.monotonic() < end:
                m = host.recv(0.5)
                if m is not None and m.arbitration_id == IDS.encoder:
                    counters.append(decode_encoder(bytes(m.data)).counter)
                    break
    finally:
        host.shutdown()
    assert counters == list(range(1, 41))
    time.sleep(0.4)
    rc, out, err = finish(proc, signal.SIGINT)
    assert rc == 0, err
    last = out.strip().splitlines()[-1]
    assert last.startswith("done:") and "cmd ok=30" in last and "ignored=10" in last  # 10 boot samples


def test_sim_over_the_hub_in_real_time_then_sigterm() -> None:
    hub = Hub(port=0, channel="vcan0").start()
    try:
        proc = start_sim("--interface", "socketcand", "--channel", "vcan0", "--host", "127.0.0.1",
                         "--port", str(hub.port), "--scenario", "2", "--truth", "--status-every", "0")
        read_until(proc, "haptics sim: scenario 2")
        host = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=hub.port)
        try:
            enc = tru = 0
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                m = host.recv(0.2)
                if m is None:
                    continue
                if m.arbitration_id == IDS.encoder:
                    enc += 1
                    host.send(can.Message(arbitration_id=IDS.brake_cmd, is_extended_id=False,
                                          data=encode_brake_cmd(BrakeCommand((0.0, 0.0, 0.0), enc & 0xFF))))
                elif m.arbitration_id == IDS.truth:
                    tru += 1
                    assert max(abs(f) for f in decode_truth(bytes(m.data)).force) < 30.0
        finally:
            host.shutdown()
        rc, out, err = finish(proc, signal.SIGTERM)
    finally:
        hub.stop()
    assert rc == 0, err
    # very loose: another process on a loaded 2-core VM, through TCP
    assert 300 < enc < 1300 and abs(tru - enc) < 50
    assert out.strip().splitlines()[-1].startswith("done:")


@pytest.mark.parametrize("text, key", [("[tx]\ndrop = 2\n", "tx.drop"), ("[oops]\n", "oops")])
def test_bad_fault_file_is_refused(tmp_path, capsys, text: str, key: str) -> None:
    p = tmp_path / "f.toml"
    p.write_text(text)
    assert main(["sim", "--slcan", "--faults", str(p)]) == 2
    assert key in capsys.readouterr().err


def test_unknown_scenario_is_refused(capsys) -> None:
    assert main(["sim", "--slcan", "--scenario", "99"]) == 2
    assert "unknown scenario" in capsys.readouterr().err
