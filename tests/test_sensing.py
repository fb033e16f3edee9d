"""Sensing config and the host-side encoder decode, against the encoder node's own quantiser."""

from __future__ import annotations

import math
import random
from fractions import Fraction

import pytest

from driver.protocol import (
    EncoderSample,
    counts_to_rad,
    decode_angles,
    decode_encoder,
    decode_wire,
    encode_encoder,
)
from estimator.kalman import KalmanVelocity, tuned_q
from estimator.sensing import STAGGERED, Sensing, decode_register
from firmware_sim.encoder_node import EncoderNode, quantise, staggered_offsets, to_wire


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("bits", [12, 14, 16])
def test_wire_decode_centres_the_floor_quantiser(bits):
    """Through the node's quantiser, its wire conversion and the codec, the decoded angle is
    within half a count of θ + offset and has ~zero mean error (the raw wire angle is biased by
    −LSB/2: the node floors)."""
    rng = random.Random(bits)
    lsb = 2 * math.pi / 2**bits
    offsets = staggered_offsets(bits)
    errs, raw = [], []
    for _ in range(4000):
        th = rng.uniform(-math.pi, math.pi)
        j = rng.randrange(3)
        w = to_wire(quantise(th, bits, offsets[j]), bits)
        frame = encode_encoder(EncoderSample((w, 0, 0), 0, 0))  # through the codec too
        w = decode_encoder(frame).counts[0]
        e = _wrap(decode_wire(w, bits) - (th + offsets[j]))
        assert -lsb / 2 - 1e-12 <= e <= lsb / 2 + 1e-12
        errs.append(e)
        raw.append(_wrap(counts_to_rad(w) - (th + offsets[j])))
    mean = sum(errs) / len(errs)
    assert abs(mean) < 0.03 * lsb
    assert sum(raw) / len(raw) == pytest.approx(-lsb / 2, abs=0.03 * lsb)
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert rms == pytest.approx(lsb / math.sqrt(12), rel=0.05)


def test_decode_matches_exact_arithmetic():
    """Exact rational check: counts c of a 14-bit encoder decode to (c/4 + 1/2)·2π/16384."""
    for c in (-32768, -4, 0, 4, 32764, 12345 * 4):
        exact = (Fraction(c, 4) + Fraction(1, 2)) * 2 / 16384
        assert decode_wire(c, 14) == pytest.approx(float(exact) * math.pi, abs=1e-15)
    assert decode_angles((0, 4, -4), 14) == (decode_wire(0, 14), decode_wire(4, 14), decode_wire(-4, 14))


def test_decode_register_wraps_and_centres():
    bits = 24
    lsb = 2 * math.pi / 2**bits
    for th in (-math.pi, -3.0, -1e-9, 0.0, 1e-9, 1.0, 3.14159, math.pi - 1e-9):
        q = quantise(th, bits)
        d = decode_register(q, bits)
        assert -math.pi <= d < math.pi
        assert abs(_wrap(d - th)) <= lsb / 2 + 1e-12
    with pytest.raises(ValueError, match="outside"):
        decode_register(1 << 24, 24)


def test_staggered_offsets_match_the_encoder_node():
    for bits in (12, 14, 16):
        s = Sensing("encoder_kalman", bits)
        assert s.offsets_counts == STAGGERED
        assert s.offsets_rad == pytest.approx(staggered_offsets(bits), abs=1e-18)


def test_sensing_decode_equals_a_real_encoder_node_frame():
    """The host decode of an EncoderNode frame's counts = the angle the host should see."""
    s = Sensing("encoder_kalman", 14)
    node = EncoderNode(bits=14, offsets=s.offsets_rad, boot_samples=1)
    th = (0.1759, 2.2557, 1.5493)
    frames, _ = node.tick(th)
    enc = [d for i, d in frames if i == node.ids.encoder]
    counts = decode_encoder(enc[0]).counts
    lsb = 2 * math.pi / 2**14
    for j, a in enumerate(decode_angles(counts, 14)):
        assert abs(a - (th[j] + s.offsets_rad[j])) <= lsb / 2 + 1e-12


def test_velocity_filter_from_sensing():
    assert Sensing().velocity_filter(1e-3) is None
    kf = Sensing("encoder_kalman", 12).velocity_filter(1e-3)
    assert isinstance(kf, KalmanVelocity) and kf.q == tuned_q(12) and kf.bits == 12
    assert Sensing("encoder_kalman", 14, q=9.0).velocity_filter(2e-3).q == 9.0


@pytest.mark.parametrize("kw,match", [
    ({"kind": "encoder"}, "kind"), ({"encoder_bits": 40}, "encoder_bits"),
    ({"encoder_bits": True}, "encoder_bits"), ({"q": 0.0}, "q"),
    ({"offsets_counts": (0.0, 1.0)}, "offsets"), ({"offsets_counts": (0.0, math.nan, 0.0)}, "offsets"),
])
def test_bad_sensing(kw, match):
    with pytest.raises(ValueError, match=match):
        Sensing(**kw)


def test_from_dict_names_the_key():
    assert Sensing.from_dict({"kind": "encoder_kalman", "encoder_bits": 12}).encoder_bits == 12
    with pytest.raises(ValueError, match="sensing.bits"):
        Sensing.from_dict({"bits": 12})
    with pytest.raises(ValueError, match="key 'sensing'.*encoder_bits"):
        Sensing.from_dict({"encoder_bits": 99})
