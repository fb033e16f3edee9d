"""The struct codec must equal cantools + the DBC, bit for bit, in both directions."""

from __future__ import annotations

import math
import random

import cantools
import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import given, settings
from hypothesis import strategies as st

from driver import protocol as p

N = 3000
DB = cantools.database.load_file(str(p.DBC_PATH))
rng = random.Random(1234)


def msg(name: str):
    return DB.get_message_by_name(name)


def rand_payload(n: int) -> bytes:
    return bytes(rng.getrandbits(8) for _ in range(n))


def test_default_ids_match_dbc() -> None:
    ids = p.NodeIds()
    for can_id, name in ids.names().items():
        assert msg(name).frame_id == can_id
        assert msg(name).length == {"BRAKE_CMD": 8, "ENCODER": 8, "BRAKE_STATUS": 8, "HEARTBEAT_ENC": 6,
                                    "HEARTBEAT_BRAKE": 6, "TRUTH": 7}[name]
    assert len(DB.messages) == 6


def test_node_ids_other_base_and_validation() -> None:
    ids = p.NodeIds(0x200)
    assert (ids.brake_cmd, ids.encoder, ids.truth) == (0x200, 0x201, 0x20F)
    assert ids.to_default(0x209) == 0x109 and ids.to_default(0x301) == 0x301
    assert not set(ids.names()) & set(p.NodeIds(0x210).names())  # two devices never collide
    for bad in (-0x10, 0x105, 0x800):
        with pytest.raises(ValueError, match="node base"):
            p.NodeIds(bad)


def test_crc_matches_crccheck() -> None:
    assert p.crc8_j1850(b"123456789") == 0x4B  # published check value of CRC-8/SAE-J1850
    for _ in range(500):
        data = rand_payload(rng.randrange(0, 12))
        assert p.crc8_j1850(data) == Crc8SaeJ1850.calc(data)


def test_counter_is_fresh_brute_force() -> None:
    assert p.counter_is_fresh(None, 17)
    for last in range(256):
        for new in range(256):
            signed_gap = (new - last + 128) % 256 - 128  # independent: signed 8-bit difference
            assert p.counter_is_fresh(last, new) == (1 <= signed_gap <= 127), (last, new)


# --- decode direction: random wire bytes ---------------------------------------------------


def test_decode_encoder_vs_cantools() -> None:
    m = msg("ENCODER")
    for _ in range(N):
        data = rand_payload(8)
        ours = p.decode_encoder(data)
        raw = m.decode(data, scaling=False)
        ref = m.decode(data, decode_choices=False)
        assert ours.counts == (raw["ENC_Angle1"], raw["ENC_Angle2"], raw["ENC_Angle3"])
        assert (ours.counter, ours.status) == (ref["ENC_Counter"], ref["ENC_Status"])
        for k in range(3):
            assert math.isclose(p.counts_to_rad(ours.counts[k]), ref[f"ENC_Angle{k + 1}"],
                                rel_tol=1e-12, abs_tol=1e-15)


def test_decode_brake_cmd_vs_cantools() -> None:
    m = msg("BRAKE_CMD")
    cmax = m.get_signal_by_name("BRK_Current1").maximum
    seen = {"ok": 0, "checksum": 0, "range": 0}
    for i in range(N):
        data = bytearray(rand_payload(8))
        if i % 2:  # keep currents mostly in range so the ok path is well covered
            for k in range(3):
                data[2 * k + 1] &= 0x3F
        if i % 3:  # mostly valid checksums, computed by the independent library
            data[7] = Crc8SaeJ1850.calc(bytes(data[:7]))
        ref = m.decode(bytes(data), decode_choices=False)
        currents = (ref["BRK_Current1"], ref["BRK_Current2"], ref["BRK_Current3"])
        if Crc8SaeJ1850.calc(bytes(data[:7])) != ref["BRK_Checksum"]:
            with pytest.raises(p.FrameError) as e:
                p.decode_brake_cmd(bytes(data))
            assert e.value.reason == "checksum"
            seen["checksum"] += 1
        elif max(currents) > cmax:
            with pytest.raises(p.FrameError) as e:
                p.decode_brake_cmd(bytes(data))
            assert e.value.reason == "range"
            seen["range"] += 1
        else:
            ours = p.decode_brake_cmd(bytes(data))
            assert ours.currents == currents  # exactly equal floats
            assert ours.counter == ref["BRK_Counter"]
            seen["ok"] += 1
    assert min(seen.values()) > 100, seen


def test_decode_status_heartbeat_truth_vs_cantools() -> None:
    st_m, hb_m, tr_m = msg("BRAKE_STATUS"), msg("HEARTBEAT_BRAKE"), msg("TRUTH")
    for _ in range(N):
        data = rand_payload(8)
        ref = st_m.decode(data, decode_choices=False)
        ours = p.decode_brake_status(data)
        assert ours.currents == (ref["BST_Current1"], ref["BST_Current2"], ref["BST_Current3"])
        assert (ours.faults, ours.watchdog) == (ref["BST_Faults"], ref["BST_Watchdog"])

        data = rand_payload(6)
        if rng.random() < 0.8:
            data = bytes([rng.randrange(3)]) + data[1:]
        ref = hb_m.decode(data, decode_choices=False)
        if ref["HB_State"] > hb_m.get_signal_by_name("HB_State").maximum:
            with pytest.raises(p.FrameError, match="range"):
                p.decode_heartbeat(data)
        else:
            hb = p.decode_heartbeat(data)
            assert hb == p.Heartbeat(ref["HB_State"], (ref["HB_FwMajor"], ref["HB_FwMinor"],
                                                       ref["HB_FwPatch"]), ref["HB_Rejected"])

        data = rand_payload(7)
        ref = tr_m.decode(data)
        tr = p.decode_truth(data)
        assert tr == p.Truth((ref["TRU_ForceX"], ref["TRU_ForceY"], ref["TRU_ForceZ"]), ref["TRU_Counter"])


# --- encode direction: random physical values ----------------------------------------------


def test_encode_encoder_vs_cantools() -> None:
    m = msg("ENCODER")
    for _ in range(N):
        counts = tuple(rng.randrange(-32768, 32768) for _ in range(3))
        s = p.EncoderSample(counts, rng.randrange(256), rng.randrange(256))
        ref = m.encode({"ENC_Angle1": counts[0], "ENC_Angle2": counts[1], "ENC_Angle3": counts[2],
                        "ENC_Counter": s.counter, "ENC_Status": s.status}, scaling=False)
        assert p.encode_encoder(s) == ref
        assert p.decode_encoder(ref) == s


def test_encode_brake_cmd_vs_cantools() -> None:
    m = msg("BRAKE_CMD")
    for i in range(N):
        if i % 2:  # arbitrary floats exercise rounding; grid values exercise exactness
            cur = tuple(rng.uniform(0.0, 2.0) for _ in range(3))
        else:
            cur = tuple(rng.randrange(20001) * 0.0001 for _ in range(3))
        counter = rng.randrange(256)
        sig = {"BRK_Current1": cur[0], "BRK_Current2": cur[1], "BRK_Current3": cur[2],
               "BRK_Counter": counter, "BRK_Checksum": 0}
        head = m.encode(sig)[:7]
        sig["BRK_Checksum"] = Crc8SaeJ1850.calc(head)
        ref = m.encode(sig)
        assert p.encode_brake_cmd(p.BrakeCommand(cur, counter)) == ref
        back = p.decode_brake_cmd(ref)
        assert back.counter == counter
        assert all(abs(a - b) <= 0.00005 + 1e-12 for a, b in zip(back.currents, cur, strict=True))


def test_encode_status_heartbeat_truth_vs_cantools() -> None:
    st_m, hb_m, tr_m = msg("BRAKE_STATUS"), msg("HEARTBEAT_ENC"), msg("TRUTH")
    for _ in range(N):
        cur = tuple(rng.uniform(-3.2768, 3.2767) for _ in range(3))
        s = p.BrakeStatus(cur, rng.randrange(256), rng.randrange(256))
        ref = st_m.encode({"BST_Current1": cur[0], "BST_Current2": cur[1], "BST_Current3": cur[2],
                           "BST_Faults": s.faults, "BST_Watchdog": s.watchdog})
        assert p.encode_brake_status(s) == ref

        h = p.Heartbeat(rng.randrange(3), tuple(rng.randrange(256) for _ in range(3)), rng.randrange(65536))
        ref = hb_m.encode({"HB_State": h.state, "HB_FwMajor": h.fw[0], "HB_FwMinor": h.fw[1],
                           "HB_FwPatch": h.fw[2], "HB_Rejected": h.rejected})
        assert p.encode_heartbeat(h) == ref
        assert p.decode_heartbeat(ref) == h

        f = tuple(rng.uniform(-32.768, 32.767) for _ in range(3))
        t = p.Truth(f, rng.randrange(256))
        ref = tr_m.encode({"TRU_ForceX": f[0], "TRU_ForceY": f[1], "TRU_ForceZ": f[2],
                           "TRU_Counter": t.counter})
        assert p.encode_truth(t) == ref


# --- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [-0.001, 2.0001, math.nan, math.inf, -math.inf])
def test_brake_cmd_out_of_range_rejected(value: float) -> None:
    with pytest.raises(p.FrameError) as e:
        p.encode_brake_cmd(p.BrakeCommand((0.1, value, 0.1), 1))
    assert e.value.reason == "range" and "BRAKE_CMD" in str(e.value)


def test_encode_range_errors() -> None:
    cases = [
        (p.encode_encoder, p.EncoderSample((0, 40000, 0), 0, 0)),
        (p.encode_encoder, p.EncoderSample((0, 0, 0), 256, 0)),
        (p.encode_brake_cmd, p.BrakeCommand((0.0, 0.0, 0.0), -1)),
        (p.encode_brake_status, p.BrakeStatus((0.0, 4.0, 0.0), 0, 0)),
        (p.encode_heartbeat, p.Heartbeat(3, (1, 0, 0), 0)),
        (p.encode_heartbeat, p.Heartbeat(1, (256, 0, 0), 0)),
        (p.encode_truth, p.Truth((0.0, 0.0, 33.0), 0)),
        (p.encode_truth, p.Truth((0.0, math.nan, 0.0), 0)),
    ]
    for fn, value in cases:
        with pytest.raises(p.FrameError) as e:
            fn(value)
        assert e.value.reason == "range", (fn, value)
    # the rejected-frame counter saturates instead of failing
    assert p.decode_heartbeat(p.encode_heartbeat(p.Heartbeat(1, (1, 2, 3), 10**6))).rejected == 65535


def test_checksum_detects_every_single_bit_flip() -> None:
    good = p.encode_brake_cmd(p.BrakeCommand((0.1234, 0.5, 1.0), 200))
    for bit in range(64):
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(p.FrameError) as e:
            p.decode_brake_cmd(bytes(bad))
        assert e.value.reason == "checksum"


DECODERS = {p.decode_encoder: 8, p.decode_brake_cmd: 8, p.decode_brake_status: 8,
            p.decode_heartbeat: 6, p.decode_truth: 7}


@settings(max_examples=2000, deadline=None)
@given(data=st.binary(min_size=0, max_size=9), which=st.sampled_from(list(DECODERS)))
def test_decoders_raise_only_frame_error(data: bytes, which) -> None:
    try:
        which(data)
    except p.FrameError as e:
        assert e.reason in ("dlc", "checksum", "range")
        if len(data) != DECODERS[which]:
            assert e.reason == "dlc"
    else:
        assert len(data) == DECODERS[which]


def test_rad_to_counts_quantises() -> None:
    for bits in (12, 14, 16):
        lsb = 2 * math.pi / (1 << bits)
        for _ in range(500):
            theta = rng.uniform(-3.1, 3.1)
            c = p.rad_to_counts(theta, bits)
            assert c % (1 << (16 - bits)) == 0
            assert abs(p.counts_to_rad(c) - theta) <= lsb / 2 + 1e-12
    assert p.rad_to_counts(math.pi, 14) == -32768  # wraps into [-pi, pi)
    with pytest.raises(ValueError, match="bits"):
        p.rad_to_counts(0.0, 17)
