"""Malformed BRAKE_CMD frames (hypothesis, 10⁴ cases): rejected and counted per reason, never applied.

The expected verdict of every frame is computed here independently of the codec: a bit-by-bit
CRC-8 SAE J1850, little-endian raw currents against the 2 A wire maximum (20000 × 0.1 mA), and the
8-bit counter window (1..127 ahead of the last accepted counter). Each case calls the node's frame
handler directly (no bus), on a node whose counter history is set by one valid frame first.
"""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from driver.protocol import NodeIds
from firmware_sim.brake_node import REASONS, BrakeNode

# the conformance kit's bit-by-bit CRC: written from the standard, not from the codec's table
from tools.conformance.spec import crc8_j1850 as crc8_ref

IDS = NodeIds(0x100)
RAW_MAX = 20000  # 2 A / 0.1 mA
LSB = 1e-4  # A



def test_reference_crc_check_value() -> None:
    assert crc8_ref(b"123456789") == 0x4B  # the published check value of CRC-8 SAE J1850


def well_formed(raw: list[int], counter: int) -> bytes:
    head = b"".join(r.to_bytes(2, "little") for r in raw) + bytes((counter,))
    return head + bytes((crc8_ref(head),))


def make_frame(kind: int, rnd: bytes, n: int) -> tuple[bytes, bool]:
    """(data, is_remote) of one of six kinds, from hypothesis' random bytes."""
    u16 = [int.from_bytes(rnd[2 * i:2 * i + 2], "little") for i in range(3)]
    if kind == 0:  # random length, random bytes
        return rnd[:n], False
    if kind == 1:  # 8 random bytes; now and then a remote frame
        return rnd, rnd[7] % 16 == 0
    if kind in (2, 3):  # valid checksum, currents in range
        return well_formed([u % (RAW_MAX + 1) for u in u16], rnd[6]), False
    if kind == 4:  # valid checksum, currents anywhere (often above 2 A), incl. the boundary
        return well_formed([u if u % 4 else RAW_MAX + u % 3 - 1 for u in u16], rnd[6]), False
    data = bytearray(well_formed([u % (RAW_MAX + 1) for u in u16], rnd[6]))  # one bit flipped
    data[rnd[7] % 8] ^= 1 << (n % 8)
    return bytes(data), False


def expected(data: bytes, remote: bool, last: int | None) -> str:
    if remote or len(data) != 8:
        return "dlc"
    if crc8_ref(data[:7]) != data[7]:
        return "checksum"
    if max(int.from_bytes(data[2 * i:2 * i + 2], "little") for i in range(3)) > RAW_MAX:
        return "range"
    if last is not None and not 1 <= (data[6] - last) % 256 <= 127:
        return "stale"
    return "ok"


PRIOR = (1000, 2000, 3000)  # raw currents of the priming frame


@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.integers(0, 5), rnd=st.binary(min_size=8, max_size=8), n=st.integers(0, 8),
       last=st.none() | st.integers(0, 255))
def test_random_frame_rejected_counted_never_applied(kind: int, rnd: bytes, n: int, last: int | None) -> None:
    node = BrakeNode(IDS, boot_samples=1)
    node.tick(1e-3)  # out of BOOT
    setpoint = (0.0, 0.0, 0.0)
    if last is not None:
        assert node.handle_frame(IDS.brake_cmd, well_formed(list(PRIOR), last)) == "ok"
        setpoint = tuple(r * LSB for r in PRIOR)
    data, remote = make_frame(kind, rnd, n)
    assert node.handle_frame(0x7FF, data, remote) == "other"  # someone else's frame: not counted
    verdict = node.handle_frame(IDS.brake_cmd, data, remote)
    want = expected(data, remote, last)
    assert verdict == want, (data.hex(), remote, last)
    if want == "ok":
        setpoint = tuple(int.from_bytes(data[2 * i:2 * i + 2], "little") * LSB for i in range(3))
    tally = dict.fromkeys(REASONS, 0)
    if want != "ok":
        tally[want] = 1
    assert node.rejected == tally
    assert node.rejected_total == sum(tally.values())
    assert node.accepted == (last is not None) + (want == "ok")
    assert max(abs(a - b) for a, b in zip(node.setpoint, setpoint, strict=True)) < 1e-12
    cur, torque, _ = node.tick(1e-3)  # what reaches the coils: only ever an accepted setpoint
    lim = node.max_current
    want_cur = tuple(min(s, lim) for s in setpoint)
    assert max(abs(a - b) for a, b in zip(cur, want_cur, strict=True)) < 1e-12
    assert min(torque) >= 0.0


def test_frame_kinds_cover_every_reason() -> None:
    """The generator above can produce every verdict (else the fuzz test could pass vacuously)."""
    seen = set()
    for kind in range(6):
        for b in range(256):
            rnd = bytes((b, b ^ 0x5A, (b * 7) & 0xFF, b, 0x4E, b >> 1, b, (b * 13) & 0xFF))
            data, remote = make_frame(kind, rnd, b % 9)
            seen.add(expected(data, remote, 100))
    assert seen == {"ok", *REASONS}
