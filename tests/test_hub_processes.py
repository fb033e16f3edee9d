"""The hub joins SEPARATE processes that use python-can's unmodified socketcand client (and can.logger)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can

N = 2000
ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}  # can.logger's "Connected to" line must not sit in a buffer

# Uses nothing of the project: only the stock python-can client.
PEER = r"""
import json, logging, sys, time
import can
logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)
role, port, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])

def frames(tag):
    for i in range(n):
        ext = i % 7 == 0
        can_id = (tag << 20 | i) if ext else (tag << 8 | i % 256)
        data = (i.to_bytes(4, "little") + bytes([tag, 0xFF, 0x00, i % 251]))[: i % 9]
        yield can.Message(arbitration_id=can_id, is_extended_id=ext, data=data)

def receive():
    got = []
    deadline = time.monotonic() + 30
    while len(got) < n and time.monotonic() < deadline:
        m = bus.recv(timeout=1.0)
        if m is not None:
            got.append([m.arbitration_id, m.is_extended_id, bytes(m.data).hex()])
    return got

bus = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=port, tcp_tune=True)
time.sleep(0.3)  # past the hub's join delay
print("ready", flush=True)
sys.stdin.readline()
if role == "A":
    for m in frames(1):
        bus.send(m)
    got = receive()
else:
    got = receive()
    for m in frames(2):
        bus.send(m)
print(json.dumps(got), flush=True)
time.sleep(0.3)
bus.shutdown()
"""


def expected(tag: int) -> list[list]:
    out = []
    for i in range(N):
        ext = i % 7 == 0
        can_id = (tag << 20 | i) if ext else (tag << 8 | i % 256)
        data = (i.to_bytes(4, "little") + bytes([tag, 0xFF, 0x00, i % 251]))[: i % 9]
        out.append([can_id, ext, data.hex()])
    return out


def start_hub() -> tuple[subprocess.Popen, int]:
    hub = subprocess.Popen([sys.executable, "-m", "tools.cli", "hub", "--port", "0"], cwd=ROOT,
                           stdout=subprocess.PIPE, text=True, env=ENV)
    assert hub.stdout is not None
    line = hub.stdout.readline()
    m = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
    assert m, line
    return hub, int(m.group(1))


def test_two_processes_both_directions_with_can_logger(tmp_path: Path) -> None:
    hub, port = start_hub()
    procs: list[subprocess.Popen] = []
    try:
        log_file = tmp_path / "stock.log"
        logger = subprocess.Popen(
            [sys.executable, "-m", "can.logger", "-i", "socketcand", "-c", "vcan0", "-f", str(log_file),
             "--bus-kwargs", "host=127.0.0.1", f"port={port}"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=ENV)
        procs.append(logger)
        assert logger.stdout is not None and logger.stdout.readline().startswith("Connected to")
        peers = {role: subprocess.Popen([sys.executable, "-c", PEER, role, str(port), str(N)],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=ENV)
                 for role in "AB"}
        procs += peers.values()
        for p in peers.values():
            assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        time.sleep(0.2)  # the logger is past the hub's join delay too
        for p in peers.values():
            assert p.stdin is not None
            p.stdin.write("go\n")
            p.stdin.flush()
        results = {}
        for role, p in peers.items():
            out, _ = p.communicate(timeout=60)
            results[role] = json.loads(out.strip().splitlines()[-1])
        assert results["B"] == expected(1)  # A -> B: none lost, order kept, payload intact
        assert results["A"] == expected(2)  # B -> A

        time.sleep(0.3)
        logger.send_signal(signal.SIGINT)
        logger.communicate(timeout=20)
        logged = list(can.LogReader(str(log_file)))
        assert len(logged) == 2 * N
        assert [m.arbitration_id for m in logged] == [e[0] for e in expected(1) + expected(2)]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        hub.send_signal(signal.SIGTERM)
        out, _ = hub.communicate(timeout=10)
    assert hub.returncode == 0
    assert f"{2 * N} frames in" in out, out


def test_hub_cli_refuses_busy_port() -> None:
    hub, port = start_hub()
    try:
        second = subprocess.run([sys.executable, "-m", "tools.cli", "hub", "--port", str(port)], cwd=ROOT,
                                capture_output=True, text=True, timeout=30, env=ENV)
        assert second.returncode == 1 and f"127.0.0.1:{port}" in second.stdout
    finally:
        hub.send_signal(signal.SIGINT)
        hub.communicate(timeout=10)
    assert hub.returncode == 0


def test_sim_start_hub_is_the_bus_from_its_own_thread() -> None:
    # `haptics sim --start-hub` with no hub listening: the emulator drives the hub itself
    import socket

    from driver.protocol import BrakeCommand, NodeIds, encode_brake_cmd

    with socket.socket() as so:  # a free port (python-can's config refuses port 0)
        so.bind(("127.0.0.1", 0))
        free = so.getsockname()[1]
    sim = subprocess.Popen([sys.executable, "-m", "tools.cli", "sim", "--start-hub", "--port", str(free),
                            "--scenario", "1", "--status-every", "0", "--spin", "0.0003"],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV)
    try:
        assert sim.stdout is not None
        line = sim.stdout.readline()
        m = re.search(r"hub on 127\.0\.0\.1:(\d+) \(in-process\)", line)
        assert m, line
        ids = NodeIds()
        bus = can.Bus(interface="socketcand", host="127.0.0.1", port=int(m.group(1)), channel="vcan0")
        try:
            answered, end = 0, time.monotonic() + 30.0
            while answered < 300 and time.monotonic() < end:
                msg = bus.recv(0.5)
                if msg is not None and msg.arbitration_id == ids.encoder:
                    cmd = encode_brake_cmd(BrakeCommand((0.1, 0.0, 0.0), answered & 0xFF))
                    bus.send(can.Message(arbitration_id=ids.brake_cmd, is_extended_id=False, data=cmd))
                    answered += 1
        finally:
            bus.shutdown()
        assert answered == 300
    finally:
        sim.send_signal(signal.SIGTERM)
        out, _ = sim.communicate(timeout=20)
    assert sim.returncode == 0, out
    done = re.search(r"cmd ok=(\d+)", out)
    assert done and int(done.group(1)) >= 250, out  # the commands reached the brake node
