"""Encoder node: quantisation against exact rational arithmetic, wire format, counter, life cycle."""

from __future__ import annotations

import math
import random
from fractions import Fraction

import pytest

from driver.protocol import (
    ENC_STATUS_GLITCH,
    ENC_STATUS_OK,
    ENC_STATUS_REBOOT,
    NODE_BOOT,
    NODE_OPERATIONAL,
    NodeIds,
    counts_to_rad,
    decode_encoder,
    decode_heartbeat,
    rad_to_counts,
)
from firmware_sim.encoder_node import EncoderNode, quantise, staggered_offsets, to_wire
from firmware_sim.faults import FaultConfig, FaultInjector, GlitchFaults

PI = Fraction("3.14159265358979323846264338327950288419716939937510582097494459")
IDS = NodeIds(0x120)


def exact_cell(theta: float, bits: int) -> tuple[int, float]:
    """The q with q·2π/2^bits ≤ θ < (q+1)·2π/2^bits, by exact search; and θ's distance to the
    nearest grid line in LSB (to skip ties the float formula may legitimately round either way)."""
    x = Fraction(theta) * (1 << bits) / (2 * PI)  # θ in LSB, exactly (π to 60 digits)
    q = int(x)  # toward zero
    while q > x:
        q -= 1
    while q + 1 <= x:
        q += 1
    frac = x - q
    return q, float(min(frac, 1 - frac))


@pytest.mark.parametrize("bits", [8, 12, 14, 16])
def test_quantise_matches_exact_floor(bits: int) -> None:
    rng = random.Random(bits)
    checked = 0
    for _ in range(5000):
        theta = rng.uniform(-7.0, 7.0)
        q, dist = exact_cell(theta, bits)
        if dist < 1e-6:
            continue
        assert quantise(theta, bits) == q % (1 << bits), theta
        checked += 1
    assert checked > 4900


def test_quantise_with_offset_is_a_shifted_grid() -> None:
    bits, off = 14, 0.37e-4
    for theta in (0.1758722049468023, -0.5, 1.234567):
        q, _ = exact_cell(theta + off, bits)
        assert quantise(theta, bits, off) == q % (1 << bits)


@pytest.mark.parametrize("bits", [10, 14, 16])
def test_wire_counts_are_the_register_in_1_65536_rev(bits: int) -> None:
    rng = random.Random(1)
    lsb = 2 * math.pi / (1 << bits)
    for _ in range(2000):
        theta = rng.uniform(-3.2, 3.2)
        q = quantise(theta, bits)
        w = to_wire(q, bits)
        assert -32768 <= w <= 32767 and w % (1 << (16 - bits)) == 0
        # decoded angle ≡ q·LSB (mod 2π), in [−π, π)
        ang = counts_to_rad(w)
        assert -math.pi <= ang < math.pi
        assert math.remainder(ang - q * lsb, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        # the protocol's rounding helper (round to nearest), fed a point a quarter into the cell
        assert rad_to_counts((q + 0.25) * lsb, bits) == w
        # floor: the decoded angle is at most one LSB below the truth (mod 2π), never above
        err = math.remainder(theta - ang, 2 * math.pi)
        assert 0.0 <= err < lsb + 1e-12


def test_staggered_offsets_misalign_the_three_grids() -> None:
    bits = 14
    lsb = 2 * math.pi / (1 << bits)
    offs = staggered_offsets(bits)
    steps = 3000
    edges = [[], [], []]
    prev = None
    for i in range(steps + 1):
        theta = 0.3 + 6 * lsb * i / steps
        q = [quantise(theta, bits, o) for o in offs]
        if prev is not None:
            for j in range(3):
                if q[j] != prev[j]:
                    edges[j].append(theta)
        prev = q
    assert all(len(e) == 6 for e in edges)
    # the grid lines of joint j sit j/3 LSB earlier than joint 0's
    for j in (1, 2):
        for a, b in zip(edges[0], edges[j], strict=True):
            assert (a - b) / lsb == pytest.approx(j / 3, abs=2 * 6 / steps)


def test_counter_wraps_status_and_heartbeats() -> None:
    node = EncoderNode(IDS, bits=14, boot_samples=4)
    theta = (0.1, -0.2, 0.3)
    samples, beats = [], []
    for n in range(600):
        frames, counter = node.tick(theta)
        for can_id, data in frames:
            if can_id == IDS.encoder:
                samples.append(decode_encoder(data))
            elif can_id == IDS.heartbeat_encoder:
                beats.append((n, decode_heartbeat(data).state))
            else:
                raise AssertionError(f"unexpected frame id 0x{can_id:X}")
        assert counter == n % 256
    assert [s.counter for s in samples] == [n % 256 for n in range(600)]
    assert [s.status for s in samples[:5]] == [ENC_STATUS_REBOOT] * 4 + [ENC_STATUS_OK]
    want = tuple(to_wire(quantise(t, 14), 14) for t in theta)
    assert all(s.counts == want for s in samples)
    assert beats == [(0, NODE_BOOT), (4, NODE_OPERATIONAL)] + [(n, NODE_OPERATIONAL) for n in (100, 200, 300,
                                                                                                  400, 500)]
    node.reboot()
    frames, counter = node.tick(theta)
    assert counter == 0
    assert decode_heartbeat(dict(frames)[IDS.heartbeat_encoder]).state == NODE_BOOT


def test_glitch_jumps_one_joint_and_flags_it() -> None:
    inj = FaultInjector(FaultConfig(seed=3, glitch=GlitchFaults(rate=1.0, counts=50, flagged=True)))
    node = EncoderNode(IDS, bits=14, boot_samples=1)
    node.tick((0.1, 0.1, 0.1))
    clean = tuple(to_wire(quantise(0.1, 14), 14) for _ in range(3))
    frames, _ = node.tick((0.1, 0.1, 0.1), inj)
    s = decode_encoder(dict(frames)[IDS.encoder])
    assert s.status & ENC_STATUS_GLITCH
    diff = sorted(abs(a - b) for a, b in zip(s.counts, clean, strict=True))
    assert diff == [0, 0, 50 * 4]  # 50 counts of a 14-bit encoder = 200 wire counts
    silent = FaultInjector(FaultConfig(seed=3, glitch=GlitchFaults(rate=1.0, counts=50, flagged=False)))
    frames, _ = node.tick((0.1, 0.1, 0.1), silent)
    assert decode_encoder(dict(frames)[IDS.encoder]).status == ENC_STATUS_OK


@pytest.mark.parametrize("bits", [0, 17, 14.0])
def test_bad_resolution_is_refused(bits) -> None:
    with pytest.raises(ValueError, match="bits"):
        EncoderNode(IDS, bits=bits)


def test_a_state_change_precedes_its_sample_and_the_periodic_heartbeat_follows() -> None:
    # the ENCODER frame clocks the host's loop: nothing routine may queue ahead of it, while a
    # new state (boot, operational) must be known before the sample it applies to
    node = EncoderNode(IDS, bits=14, boot_samples=4)
    order = {}
    for n in range(201):
        frames, _ = node.tick((0.1, -0.2, 0.3))
        order[n] = ["hb" if i == IDS.heartbeat_encoder else "enc" for i, _ in frames]
    assert order[0] == ["hb", "enc"] and order[4] == ["hb", "enc"]  # BOOT, then OPERATIONAL
    assert order[100] == ["enc", "hb"] and order[200] == ["enc", "hb"]
    assert all(order[n] == ["enc"] for n in order if n not in (0, 4, 100, 200))
