"""`haptics log` loses nothing: frames sent through the hub by another process == frames in the file."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import can
import pytest

from driver.bus.hub import Hub

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}

# Another process, stock python-can only: N frames on ID 0x101, paced at RATE Hz on absolute deadlines
# (RATE 0 = back to back). Payload = frame index, so order and completeness can be checked.
SENDER = r"""
import logging, sys, time
import can
logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)
port, n, rate = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
bus = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=port, tcp_tune=True)
t0 = time.perf_counter()
for i in range(n):
    if rate:
        delay = t0 + i / rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    bus.send(can.Message(arbitration_id=0x101, is_extended_id=False,
                         data=i.to_bytes(4, "little") + b"\x10\x20\x30\x40"))
print(n, time.perf_counter() - t0, flush=True)
time.sleep(0.2)
bus.shutdown()
"""


def start_logger(port: int, out: Path, *extra: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "tools.cli", "log", "--interface", "socketcand",
                          "--channel", "vcan0", "--port", str(port), str(out), *extra],
                         cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stderr is not None
    line = p.stderr.readline()
    assert "recording" in line, line + p.stderr.read()
    return p


def stop_logger(p: subprocess.Popen, sig: int) -> str:
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    return out


def read_indices(files: list[Path]) -> list[int]:
    got = []
    for f in files:
        for m in can.LogReader(str(f)):
            assert m.arbitration_id == 0x101 and bytes(m.data[4:]) == b"\x10\x20\x30\x40"
            got.append(int.from_bytes(bytes(m.data[:4]), "little"))
    return got


def send(port: int, n: int, rate: float) -> None:
    done = subprocess.run([sys.executable, "-c", SENDER, str(port), str(n), str(rate)], env=ENV,
                          capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.split()[0] == str(n)


@pytest.fixture
def hub():
    h = Hub(port=0).start()
    yield h
    h.stop()


def test_1khz_for_10s_nothing_lost(hub: Hub, tmp_path: Path) -> None:
    out = tmp_path / "run.blf"
    logger = start_logger(hub.port, out)
    try:
        send(hub.port, 10_000, 1000.0)
    finally:
        text = stop_logger(logger, signal.SIGINT)
    assert hub.stats.dropped == 0
    assert read_indices([out]) == list(range(10_000))
    assert re.search(r"\b10000 frames written", text), text


def test_formats_rotation_and_sigterm(hub: Hub, tmp_path: Path) -> None:
    n = 3000
    outs = {"asc": tmp_path / "a.asc", "log": tmp_path / "b.log", "csv": tmp_path / "c.csv",
            "rot": tmp_path / "rot" / "r.log"}
    loggers = {k: start_logger(hub.port, p, *(["--rotate-size", "20000"] if k == "rot" else []))
               for k, p in outs.items()}
    try:
        send(hub.port, n, 0.0)  # back to back
    finally:
        texts = {k: stop_logger(p, signal.SIGTERM) for k, p in loggers.items()}
    for k in ("asc", "log", "csv"):
        assert read_indices([outs[k]]) == list(range(n)), k
        assert f"{n} frames written" in texts[k]
    parts = sorted(outs["rot"].parent.glob("r_*#*.log"), key=lambda f: f.name.split("#")[1])
    assert len(parts) >= 3  # ~130 KB of .log text in 20 kB parts
    assert read_indices([*parts, outs["rot"]]) == list(range(n))


def test_bad_output_and_missing_hub(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cases = [([str(tmp_path / "x.db")], 2, ".db is refused"),
             ([str(tmp_path / "x.xyz")], 2, "unsupported log format '.xyz'"),
             ([str(tmp_path / "x.blf"), "--rotate-size", "10"], 2, "too small"),
             ([str(tmp_path / "x.blf"), "--port", str(port)], 1, "haptics hub")]
    for argv, code, text in cases:
        r = subprocess.run([sys.executable, "-m", "tools.cli", "log", *argv], cwd=ROOT, env=ENV,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == code and text in r.stderr, (argv, r.stderr)
