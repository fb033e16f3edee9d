"""`cantools decode <dbc>` on a candump-style .log written by python-can prints physical values."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import can

from driver import protocol as p


def _cantools_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("cantools")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("cantools")
    return [found] if found else [sys.executable, "-m", "cantools"]


def test_cantools_cli_decodes_captured_log(tmp_path: Path) -> None:
    ids = p.NodeIds()
    frames = [
        (ids.brake_cmd, p.encode_brake_cmd(p.BrakeCommand((0.25, 0.5, 0.0123), 3))),
        (ids.encoder, p.encode_encoder(p.EncoderSample((16384, -8192, 4), 9, p.ENC_STATUS_GLITCH))),
        (ids.brake_status, p.encode_brake_status(p.BrakeStatus((0.2, 0.0, -0.001), p.FAULT_WATCHDOG, 1))),
        (ids.heartbeat_brake, p.encode_heartbeat(p.Heartbeat(p.NODE_FAULT, (1, 2, 3), 42))),
        (ids.truth, p.encode_truth(p.Truth((1.5, -2.25, 30.0), 9))),
        (0x7E5, b"\x01\x02"),  # not in the DBC
    ]
    log = tmp_path / "capture.log"
    writer = can.Logger(str(log))
    for k, (can_id, data) in enumerate(frames):
        writer(can.Message(timestamp=100.0 + k * 0.001, arbitration_id=can_id, is_extended_id=False,
                           data=data, channel="vcan0"))
    writer.stop()

    with log.open() as f:
        out = subprocess.run(_cantools_cmd() + ["decode", "--single-line", str(p.DBC_PATH)], stdin=f,
                             capture_output=True, text=True, timeout=60, check=True).stdout
    lines = out.splitlines()
    assert len(lines) == len(frames), out
    # physical values, computed here independently of the codec (quarter and half revolution in rad)
    assert "BRK_Current1: 0.25 A" in lines[0] and "BRK_Current3: 0.0123 A" in lines[0]
    assert f"ENC_Angle1: {math.pi / 2} rad" in lines[1] or "ENC_Angle1: 1.5707963" in lines[1]
    assert "ENC_Angle2: -0.78539816" in lines[1] and "ENC_Status: 1" in lines[1]
    assert "BST_Current3: -0.001 A" in lines[2] and "BST_Watchdog: EXPIRED" in lines[2]
    assert "HEARTBEAT_BRAKE" in lines[3] and "HB_State: FAULT" in lines[3] and "HB_Rejected: 42" in lines[3]
    assert "TRU_ForceY: -2.25 N" in lines[4] and "TRU_ForceZ: 30.0 N" in lines[4]
    assert "7E5" in lines[5] and "Unknown frame id" in lines[5]
