"""On a real SocketCAN channel, two independent client processes record a lockstep emulator run:

* ``haptics log --interface socketcan`` writes a candump .log, and ``cantools decode`` with the
  project's DBC reads physical values out of it that match what was sent (commands) and simulated
  (true angles and forces);
* python-can's own ``python -m can.logger -i socketcan`` sees exactly the frames the emulator sent.

Synchronisation without sleeps: after the run the host sends one sentinel frame; once can.logger has
printed it, every earlier frame is in both loggers' socket queues (one channel, delivered in order).
"""

from __future__ import annotations

import math
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from driver.protocol import DBC_PATH, NodeIds
from firmware_sim.emulator import Emulator
from socketcan.lockstep_host import LockstepHost, RecordingBus

pytestmark = pytest.mark.socketcan

IDS = NodeIds()  # the DBC's own IDs, so cantools names the frames
N, BOOT = 40, 3
SENTINEL = 0x7EF  # not in the DBC; no device uses it
START_TIMEOUT = 180.0  # s, a Python process importing python-can inside the emulated guest is slow
ENC_LSB = 2 * math.pi / 2**14  # the emulator's 14-bit encoder


def currents(k: int) -> tuple[float, float, float]:
    return (round(0.0123 * (k % 7), 4), 0.25, round(0.5 - 0.01 * k, 4))


class LineReader(threading.Thread):
    """Collects a process's output lines; ``wait_for(pattern)`` blocks until one matches."""

    def __init__(self, stream) -> None:
        super().__init__(daemon=True)
        self.stream, self.lines, self.cv = stream, [], threading.Condition()
        self.start()

    def run(self) -> None:
        for line in self.stream:
            with self.cv:
                self.lines.append(line.rstrip("\n"))
                self.cv.notify_all()

    def wait_for(self, pattern: str, timeout: float) -> str:
        rx, end = re.compile(pattern), time.monotonic() + timeout
        with self.cv:
            while True:
                hit = next((ln for ln in self.lines if rx.search(ln)), None)
                if hit is not None:
                    return hit
                left = end - time.monotonic()
                if left <= 0 or not self.is_alive():
                    raise AssertionError(f"no line matching {pattern!r} in {timeout} s: {self.lines[-20:]}")
                self.cv.wait(min(left, 1.0))


def cantools_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("cantools")
    return [str(exe)] if exe.exists() else [shutil.which("cantools") or "cantools"]


# python-can's Message.__str__, as can.logger prints it: "... ID:      101    S Rx ... DL:  8    01 02 ..."
PRINTED = re.compile(r"ID:\s+([0-9a-fA-F]+)\s.*?DL:\s+(\d+)((?:\s+[0-9a-fA-F]{2})*)")


def parse_printed(lines: list[str]) -> list[tuple[int, bytes]]:
    out = []
    for ln in lines:
        m = PRINTED.search(ln)
        if m:
            data = bytes.fromhex(m.group(3).replace(" ", ""))
            assert len(data) == int(m.group(2)), ln
            out.append((int(m.group(1), 16), data))
    return out


@pytest.fixture(scope="module")
def recorded(channel: str, subprocess_env: dict, tmp_path_factory) -> dict:
    """One lockstep run with both loggers attached; returns what was sent and what they recorded."""
    from driver.bus.transport import open_bus

    out = tmp_path_factory.mktemp("socketcan_log") / "run.log"
    root = Path(__file__).resolve().parents[2]
    hlog = subprocess.Popen([sys.executable, "-m", "tools.cli", "log", "--interface", "socketcan",
                             "--channel", channel, "--drain", "0.5", str(out)], cwd=root, env=subprocess_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    clog = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "socketcan", "-c", channel],
                            cwd=root, env=subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    h_err, c_out = LineReader(hlog.stderr), LineReader(clog.stdout)
    buses = []
    try:
        h_err.wait_for("recording", START_TIMEOUT)
        c_out.wait_for(r"Can Logger \(Started", START_TIMEOUT)
        buses = [open_bus(None, interface="socketcan", channel=channel,
                          can_filters=[{"can_id": IDS.brake_cmd, "can_mask": 0x7FF}]),
                 open_bus(None, interface="socketcan", channel=channel,
                          can_filters=[{"can_id": IDS.base, "can_mask": 0x7F0}])]
        dev = RecordingBus(buses[0])
        emu = Emulator(dev, 1, ids=IDS, truth_frames=True, boot_samples=BOOT)
        host = LockstepHost(emu, buses[1], IDS)
        for k in range(N):
            host.step(k, currents(k))
        host.finish(N)
        buses[1].send(can.Message(arbitration_id=SENTINEL, is_extended_id=False, data=b"\xee" * 4))
        c_out.wait_for(f"ID:\\s+0*{SENTINEL:x}\\s", START_TIMEOUT)
    finally:
        for p in (hlog, clog):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in (hlog, clog):
            try:
                p.wait(60)
            except subprocess.TimeoutExpired:
                p.kill()
        for b in buses:
            b.shutdown()
    h_out = hlog.stdout.read() if hlog.stdout else ""
    assert hlog.returncode == 0, "\n".join(h_err.lines) + h_out
    c_out.join(10)
    return {"emu": emu, "host": host, "sent": dev.sent, "log": out, "haptics_log_stdout": h_out,
            "can_logger": parse_printed(c_out.lines)}


def test_can_logger_process_sees_the_emulators_frames(recorded: dict) -> None:
    seen = recorded["can_logger"]
    device = [f for f in seen if f[0] != IDS.brake_cmd and f[0] != SENTINEL]
    assert device == recorded["sent"]  # every frame, in order, bit for bit
    assert len(device) >= 2 * N  # ENCODER + TRUTH per sample at least
    cmds = [f[1] for f in seen if f[0] == IDS.brake_cmd]
    assert len(cmds) == N and seen[-1] == (SENTINEL, b"\xee" * 4)


def test_haptics_log_records_and_cantools_decodes(recorded: dict) -> None:
    frames = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(recorded["log"]))]
    assert frames == recorded["can_logger"]  # both independent clients saw the same traffic
    assert f"{len(frames)} frames written" in recorded["haptics_log_stdout"]

    with open(recorded["log"]) as f:
        text = subprocess.run(cantools_cmd() + ["decode", "--single-line", str(DBC_PATH)], stdin=f,
                              capture_output=True, text=True, timeout=300, check=True).stdout
    lines = text.splitlines()
    assert len(lines) == len(frames)
    # commands: the physical currents the host sent, in order
    got = [tuple(float(v) for v in re.findall(r"BRK_Current\d: ([-\d.e]+) A", ln)) for ln in lines
           if "BRAKE_CMD(" in ln]
    np.testing.assert_allclose(got, [currents(k) for k in range(N)], rtol=0, atol=0.5e-4)  # 0.1 mA LSB
    # encoder angles: within one 14-bit count (floor quantiser) of the plant's true angles
    truth = recorded["emu"].truth()
    ang = np.array([[float(v) for v in re.findall(r"ENC_Angle\d: ([-\d.e]+) rad", ln)] for ln in lines
                    if "ENCODER(" in ln])
    assert ang.shape == (N + 1, 3)
    err = truth["theta"] - ang[:N]
    assert np.all((err >= -1e-9) & (err < ENC_LSB + 1e-9)), np.abs(err).max()
    # true hand forces in TRUTH: the operator's S1 force, to the 1 mN wire resolution
    force = np.array([[float(v) for v in re.findall(r"TRU_Force\w: ([-\d.e]+) N", ln)] for ln in lines
                      if "TRUTH(" in ln])
    assert force.shape == (N + 1, 3)
    np.testing.assert_allclose(force[:N], truth["F_user"], atol=0.5e-3 + 1e-9)
    assert np.abs(force[:, 2]).max() == pytest.approx(0.4)  # the S1 square wave's amplitude
