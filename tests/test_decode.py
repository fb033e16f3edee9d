"""`haptics decode`: DBC-decoded table / CSV of any python-can log; clear errors for bad files."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import can
import pytest

from driver import protocol as p
from tools.cli import main


def write_log(path: Path, base: int = 0x100) -> None:
    ids = p.NodeIds(base)
    frames = [
        (ids.encoder, p.encode_encoder(p.EncoderSample((16384, -32768, 4), 7, 0))),
        (ids.brake_cmd, p.encode_brake_cmd(p.BrakeCommand((0.25, 0.0, 1.5), 7))),
        (ids.brake_cmd, b"\x00" * 8),  # CRC of zeros is not zero
        (ids.heartbeat_encoder, p.encode_heartbeat(p.Heartbeat(p.NODE_OPERATIONAL, (0, 3, 1), 12))),
        (ids.truth, p.encode_truth(p.Truth((-1.25, 0.0, 29.5), 7))),
        (ids.encoder, b"\x01\x02"),  # wrong length for ENCODER
        (0x7AB, b"\xde\xad"),  # unknown
    ]
    writer = can.Logger(str(path))
    for k, (can_id, data) in enumerate(frames):
        writer(can.Message(timestamp=10.0 + k * 0.001, arbitration_id=can_id, is_extended_id=False,
                           data=data, channel="vcan0"))
    writer.stop()


def run_decode(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str, str]:
    code = main(["decode", *argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc", ".csv"])
def test_table_physical_values(tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / f"cap{suffix}"
    write_log(f)
    code, out, _ = run_decode([str(f)], capsys)
    assert code == 0
    lines = out.splitlines()
    assert len(lines) == 7
    assert "ENCODER" in lines[0] and "ENC_Angle1=1.5708 rad" in lines[0]
    assert "ENC_Angle2=-3.14159 rad" in lines[0]
    assert "BRK_Current1=0.25 A" in lines[1] and "BRK_Current3=1.5 A" in lines[1]
    assert "BAD CHECKSUM" not in lines[1] and "BAD CHECKSUM" in lines[2]
    assert "HB_State=OPERATIONAL" in lines[3] and "HB_Rejected=12 frames" in lines[3]
    assert "TRU_ForceX=-1.25 N" in lines[4] and "TRU_ForceZ=29.5 N" in lines[4]
    assert "cannot decode" in lines[5] and "data=0102" in lines[5]
    assert "7AB" in lines[6] and "(unknown)" in lines[6] and "data=DEAD" in lines[6]
    # aligned: the message name starts in the same column on every row
    names = ["ENCODER", "BRAKE_CMD", "BRAKE_CMD", "HEARTBEAT_ENC", "TRUTH", "ENCODER", "(unknown)"]
    cols = {line.index(name) for line, name in zip(lines, names, strict=True)}
    assert len(cols) == 1


def test_csv_exact_values(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "cap.blf"
    write_log(f)
    code, out, _ = run_decode([str(f), "--csv"], capsys)
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    value = {(r["message"], r["signal"]): r["value"] for r in rows if r["signal"] != "note"}
    assert math.isclose(float(value["ENCODER", "ENC_Angle1"]), math.pi / 2, rel_tol=1e-12)
    assert float(value["ENCODER", "ENC_Angle3"]) == pytest.approx(4 * 2 * math.pi / 65536, rel=1e-12)
    assert float(value["TRUTH", "TRU_ForceX"]) == -1.25
    assert value["HEARTBEAT_ENC", "HB_State"] == "OPERATIONAL"
    notes = [r["value"] for r in rows if r["signal"] == "note"]
    assert notes[0] == "BAD CHECKSUM" and "cannot decode" in notes[1] and notes[2] == "data=DEAD"
    assert {r["unit"] for r in rows if r["signal"].startswith("BRK_Current")} == {"A"}


def test_other_node_base(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "dev2.log"
    write_log(f, base=0x300)
    _, plain, _ = run_decode([str(f)], capsys)
    assert plain.count("(unknown)") == 7
    _, mapped, _ = run_decode([str(f), "--node-base", "0x300"], capsys)
    assert "BRK_Current1=0.25 A" in mapped and mapped.count("(unknown)") == 1


def test_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code, _, err = run_decode([str(tmp_path / "missing.blf")], capsys)
    assert code == 2 and "no such file" in err
    bad = tmp_path / "corrupt.blf"
    bad.write_bytes(b"this is not a BLF file at all")
    code, _, err = run_decode([str(bad)], capsys)
    assert code == 1 and "cannot read" in err and "corrupt.blf" in err
    good = tmp_path / "cap.log"
    write_log(good)
    code, _, err = run_decode([str(good), "--dbc", str(tmp_path / "nope.dbc")], capsys)
    assert code == 2 and "cannot load the DBC" in err
