"""The fault campaign (issue 6), the deterministic part: frame loss both ways and duplicates in
lockstep (tools/bench/faults/harness.py's link-aware lockstep), 10⁵ fuzzed frames, and the campaign's own
oracles checked by hand. The real-time items are in test_faults_campaign_rt.py."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from driver.config import parse_config
from driver.daemon import Daemon
from driver.protocol import BrakeCommand, EncoderSample, Heartbeat, NodeIds, encode_brake_cmd, encode_encoder
from driver.protocol import encode_heartbeat as enc_hb
from firmware_sim.emulator import Emulator
from firmware_sim.faults import FaultConfig, LinkFaults
from tools.bench.faults.dup_delay import _daemon_probe, encoder_sequence, map_commands, stale_by_sequence
from tools.bench.faults.fuzz import OUTCOMES, expected_outcome, fuzz_frames, run_fuzz_bus, run_fuzz_direct
from tools.bench.faults.harness import VERDICTS, CampaignInjector, DeviceProbe, LinkAwareLockstep, ProbeBus
from tools.bench.faults.loss import _stop_when, offline_reference, run_loss

IDS = NodeIds()
RATES = (0.0, 0.01, 0.05, 0.10)


def within(count: int, n: int, p: float, sigmas: float = 5.0) -> bool:
    """Binomial(n, p) count within ``sigmas`` standard deviations of n·p."""
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p)) + 1


@pytest.fixture(scope="module")
def loss() -> dict[float, dict]:
    return {r: run_loss(r, seed=1) for r in RATES}


@pytest.mark.parametrize("rate", RATES)
def test_loss_both_ways_the_daemon_keeps_controlling_every_sample_it_gets(loss, rate) -> None:
    r = loss[rate]
    assert not r["crashed"] and r["step_errors"] == 0 and r["lockstep_timeouts"] == 0
    assert r["samples_device"] == 3000  # S2 ran to its end
    # one control cycle per ENCODER frame that got through, none for a lost one
    assert r["samples_controlled"] == r["samples_device"] - r["encoder_frames_dropped"]
    assert r["k_follows_counter"]  # the daemon's time stays right across the gaps
    for side in ("tx", "rx"):  # the injector's loss is the configured one, both ways
        assert within(r[f"{side}_dropped"], r[f"{side}_frames"], rate), (side, r)
    if rate:
        assert r["encoder_frames_dropped"] > 0 and r["commands_dropped"] > 0
    assert math.isfinite(r["mean_direction_error_deg"]) and r["metric_samples"] > 2500


def test_no_loss_through_the_bus_gives_the_offline_numbers(loss) -> None:
    ref = offline_reference(2)
    r = loss[0.0]
    for k in ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct"):
        assert r[k] == pytest.approx(ref[k], rel=0.01), k


def test_ten_percent_loss_costs_the_estimate_little(loss) -> None:
    # ControlStep integrates the real interval since the last sample (2 ms after a lost frame)
    assert loss[0.10]["mean_direction_error_deg"] <= 1.25 * loss[0.0]["mean_direction_error_deg"]


def test_the_lockstep_loss_run_is_deterministic() -> None:
    a, b = run_loss(0.1, seed=4, duration=0.5), run_loss(0.1, seed=4, duration=0.5)
    np.testing.assert_array_equal(a["_t"], b["_t"])
    np.testing.assert_array_equal(a["_F_hat"], b["_F_hat"])
    c = run_loss(0.1, seed=5, duration=0.5)
    assert len(c["_t"]) != len(a["_t"]) or not np.array_equal(c["_t"], a["_t"])


def test_duplicates_both_ways_are_counted_and_no_command_is_applied_twice(bus_pair) -> None:
    dev, host = bus_pair
    cfg = FaultConfig(seed=5, tx=LinkFaults(duplicate=0.05), rx=LinkFaults(duplicate=0.05))
    inj = CampaignInjector(cfg, IDS, clean_until=0.02)
    emu = Emulator(dev, 3, clock=LinkAwareLockstep(inj))
    emu.faults = inj
    probe = DeviceProbe(emu)
    bus = ProbeBus(host)
    daemon = Daemon(bus, parse_config({"scene": {"type": "profile", "scenario": 3},
                                       "loop": {"stale_limit": 30.0, "frame_timeout": 0.05,
                                                "status_every": 0.0}}), status=None)
    bus.extra = _daemon_probe(daemon)
    n = 1000
    emu.start(n * emu.dt)
    _stop_when(emu, daemon)
    s = daemon.run()
    emu.stop()
    dup_enc, dup_cmd = inj.duplicated_ids["tx"][IDS.encoder], inj.duplicated_ids["rx"][IDS.brake_cmd]
    assert dup_enc > 20 and dup_cmd > 20
    # the host: every copy of an ENCODER frame is a stale frame, and only those
    assert s["client"]["stale_frames"] == dup_enc and s["cycles"] == n + 1  # samples 0..n
    # the node: n answers (samples 0..n-1), 10 of them while booting; every copy rejected as stale
    b = emu.brake
    assert b.ignored == 10 and b.accepted == n - 10 and b.rejected["stale"] == dup_cmd
    assert sum(b.rejected.values()) == dup_cmd
    # each accepted frame is one the daemon sent, each at most once, in the order sent
    seq = map_commands(probe.rx, bus.sent)
    accepted = [q for q, r in zip(seq, probe.rx, strict=True) if VERDICTS[r[2]] == "ok"]
    assert min(seq) >= 0 and len(accepted) == len(set(accepted)) and accepted == sorted(accepted)


# --- fuzz -------------------------------------------------------------------------------------------
def test_fuzzed_frames_into_the_handler_crash_nothing_and_are_all_counted() -> None:
    r = run_fuzz_direct(100_000, seed=11)
    assert r["frames"] == 100_000
    assert r["crashes"] == 0, r["crash_types"]
    assert r["all_counted"], r
    # the fuzz reached every outcome, in numbers (else it could pass vacuously)
    assert all(r["expected"][k] >= 20 for k in OUTCOMES), r["expected"]


def test_fuzzed_frames_through_the_bus_while_the_daemon_runs() -> None:
    r = run_fuzz_bus(5000, seed=12, samples=1000)
    assert r["crashes"] == 0, r["error"]
    assert r["frames"] == 5000 and r["all_received"] and r["bad_match"], r
    # it went on controlling to the end: the brake node took a command within the run's last 20
    # samples, and the daemon stepped on a good share of them (the share depends on the machine's
    # speed: a lockstep device that waits 2 ms for an answer runs ahead of a slow host under the
    # fuzz — 432 to 895 of ~1000 seen, 2026-12-17)
    assert r["node_idle_at_end"] is not None and r["node_idle_at_end"] < 20, r
    assert r["cycles"] > r["samples"] / 4, r


def frame(aid: int, data: bytes, **kw) -> can.Message:
    return can.Message(arbitration_id=aid, is_extended_id=kw.pop("ext", False), data=data, **kw)


def test_expected_outcomes_by_hand() -> None:
    enc = encode_encoder(EncoderSample((1, 2, 3), 7, 0))
    assert expected_outcome(frame(IDS.encoder, enc)) == "encoder"
    assert expected_outcome(frame(IDS.encoder, enc[:7])) == "bad"
    assert expected_outcome(frame(IDS.encoder, b"", is_remote_frame=True)) == "ignored"
    assert expected_outcome(frame(IDS.encoder, enc, ext=True)) == "ignored"
    assert expected_outcome(frame(IDS.truth, bytes(7))) == "truth"
    assert expected_outcome(frame(IDS.truth, bytes(8))) == "bad"
    assert expected_outcome(frame(IDS.brake_status, bytes(8))) == "status"
    assert expected_outcome(frame(0x555, bytes(8))) == "ignored"
    for fw, want in (((0, 1, 0), "hb_brake"), ((0, 3, 0), "hb_brake"), ((1, 0, 0), "bad"),
                     ((0, 0, 9), "bad")):
        assert expected_outcome(frame(IDS.heartbeat_brake, enc_hb(Heartbeat(1, fw, 0)))) == want, fw
    assert expected_outcome(frame(IDS.heartbeat_encoder, bytes((3, 0, 1, 0, 0, 0)))) == "bad"  # state 3
    assert expected_outcome(frame(IDS.heartbeat_encoder, bytes((0, 0, 1, 0, 0, 0)))) == "hb_encoder"


def test_fuzz_frames_are_reproducible_and_varied() -> None:
    a, b = fuzz_frames(2000, 3), fuzz_frames(2000, 3)
    assert [(m.arbitration_id, bytes(m.data)) for m in a] == [(m.arbitration_id, bytes(m.data)) for m in b]
    assert {len(m.data) for m in a} == set(range(9))
    assert any(m.is_extended_id for m in a) and any(m.is_remote_frame for m in a)
    assert any(m.is_error_frame for m in a)
    assert all(m.arbitration_id != IDS.brake_cmd for m in a if not m.is_extended_id)


# --- the oracles --------------------------------------------------------------------------------------
def test_stale_by_sequence_by_hand() -> None:
    assert stale_by_sequence([0, 1, 1, 3, 2, 4]) == [False, False, True, False, True, False]
    assert stale_by_sequence([5, 3, 4], [False, True, False]) == [False, False, False]


def test_encoder_sequence_unwraps_across_the_counter_wrap() -> None:
    def sent(c: int) -> tuple:
        return (0, IDS.encoder, encode_encoder(EncoderSample((0, 0, 0), c, 0)))

    log = [sent(c) for c in (254, 255, 0, 1, 255, 2)] + [(0, IDS.truth, bytes(7))]
    assert encoder_sequence(log) == [254, 255, 256, 257, 255, 258]


def test_map_commands_takes_the_latest_identical_send() -> None:
    z = encode_brake_cmd(BrakeCommand((0.0, 0.0, 0.0), 0))
    one = encode_brake_cmd(BrakeCommand((0.1, 0.0, 0.0), 1))
    host = [(10, IDS.brake_cmd, z), (20, IDS.brake_cmd, one), (30, IDS.encoder, z), (40, IDS.brake_cmd, z)]
    node = [(15, 0, 0, z), (25, 0, 0, one), (26, 0, 5, one), (45, 0, 0, z), (50, 0, 0, b"\x00" * 8)]
    assert map_commands(node, host) == [0, 1, 1, 3, -1]
