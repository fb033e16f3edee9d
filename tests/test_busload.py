"""Bus load arithmetic: worst-case stuffing, exact stuffing of real frames, schedule and captured logs."""

from __future__ import annotations

import random
from pathlib import Path

import can
import pytest

from driver import protocol as p
from tools.buslog import busload

rng = random.Random(7)


def test_worst_case_matches_davis_closed_form() -> None:
    # Davis et al. 2007 simplify the bound to 55 + 10 s (11-bit) and 80 + 10 s (29-bit) bits for s bytes
    for s in range(9):
        assert busload.worst_case_bits(s) == 55 + 10 * s
        assert busload.worst_case_bits(s, extended=True) == 80 + 10 * s
        assert busload.unstuffed_bits(s) == 47 + 8 * s
    with pytest.raises(ValueError, match="0..8"):
        busload.worst_case_bits(9)


def test_crc15_check_value() -> None:
    bits = [(c >> (7 - k)) & 1 for c in b"123456789" for k in range(8)]
    assert busload._crc15(bits) == 0x059E  # published check value of CRC-15/CAN


def test_all_dominant_frame_by_hand() -> None:
    # ID 0, DLC 0: 34 dominant bits (CRC of zeros is 0) -> a stuff bit after every 5th: 6 stuff bits
    assert busload.exact_bits(0x000, b"") == 47 + 6


def _destuff(stuffed: list[int]) -> list[int]:
    out, run, last, skip = [], 0, None, False
    for b in stuffed:
        if skip:  # the bit after 5 equal ones is a stuff bit, and it must be the complement
            assert b != last
            skip, run, last = False, 1, b
            continue
        out.append(b)
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            skip = True
    return out


def test_exact_stuffing_properties_random_frames() -> None:
    worst_seen = {}
    for _ in range(3000):
        ext = rng.random() < 0.2
        can_id = rng.getrandbits(29 if ext else 11)
        n = rng.randrange(9)
        data = bytes(rng.choice([0x00, 0xFF, 0x0F, 0xF0, 0x83, rng.getrandbits(8)]) for _ in range(n))
        plain, stuffed = busload.stuffed_stream(can_id, data, ext)
        assert len(plain) == (54 if ext else 34) + 8 * n
        text = "".join(map(str, stuffed))
        assert "000000" not in text and "111111" not in text  # no run of 6 on the wire
        assert _destuff(stuffed) == plain  # the receiver gets the frame back
        total = busload.exact_bits(can_id, data, ext)
        assert busload.unstuffed_bits(n, ext) <= total <= busload.worst_case_bits(n, ext)
        worst_seen[n, ext] = max(worst_seen.get((n, ext), 0), total)
    # random frames get near, never past, the bound
    assert worst_seen[8, False] >= busload.worst_case_bits(8) - 12


def test_schedule_load_by_hand() -> None:
    # steady state: ENCODER + BRAKE_CMD (DLC 8) at 1 kHz, BRAKE_STATUS (8) at 100 Hz,
    # two heartbeats (DLC 6) at 10 Hz
    bits = 2 * 1000 * (55 + 80) + 100 * (55 + 80) + 2 * 10 * (55 + 60)
    s = busload.schedule_load()
    assert s["load_pct_worst"] == pytest.approx(100 * bits / 1e6)
    assert s["load_pct_worst"] <= busload.LOAD_LIMIT_PCT
    assert s["frames_per_s"] == 2120
    truth = busload.schedule_load(truth=True)  # TRUTH (DLC 7) at 1 kHz, debug only
    assert truth["load_pct_worst"] == pytest.approx(100 * (bits + 1000 * (55 + 70)) / 1e6)
    assert busload.schedule_load(bitrate=500_000)["load_pct_worst"] == pytest.approx(2 * s["load_pct_worst"])
    assert set(s["frames"]) == {"ENCODER", "BRAKE_CMD", "BRAKE_STATUS", "HEARTBEAT_ENC", "HEARTBEAT_BRAKE"}


def test_measured_load_from_captured_file(tmp_path: Path) -> None:
    f = tmp_path / "cap.blf"
    w = can.Logger(str(f))
    ids = p.NodeIds()
    sent = []
    for k in range(2000):  # 2 s: one 8-byte encoder frame per ms
        data = p.encode_encoder(p.EncoderSample((k, -k, 3 * k), k & 0xFF, 0))
        sent.append(data)
        w(can.Message(timestamp=100.0 + k * 1e-3, arbitration_id=ids.encoder, is_extended_id=False,
                      data=data))
    w.stop()
    m = busload.measured_load_file(f)
    assert m["frames"] == 2000
    assert m["frames_per_s"] == pytest.approx(1000, rel=1e-6)
    assert m["load_pct_worst"] == pytest.approx(13.5, rel=1e-6)
    exact = sum(busload.exact_bits(ids.encoder, d) for d in sent) / 2.0 / 1e6 * 100
    assert m["load_pct_exact"] == pytest.approx(exact, rel=1e-6)
    with pytest.raises(ValueError, match="at least two frames"):
        busload.measured_load([can.Message(arbitration_id=1, is_extended_id=False)])


def test_cli(capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    assert busload.main([]) == 0
    out = capsys.readouterr().out
    assert "28.6 % worst case" in out and "TRUTH" in out
    assert busload.main([str(tmp_path / "missing.blf")]) == 1
