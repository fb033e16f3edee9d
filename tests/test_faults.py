"""Fault injection: seeded rates near the configured values, corruption caught by the checksum,
duplicates caught by the counter, reboots visible in the heartbeats, delays, configuration errors."""

from __future__ import annotations

import itertools
import math

import can
import pytest

from driver.protocol import (
    ENC_STATUS_REBOOT,
    NODE_BOOT,
    NODE_OPERATIONAL,
    BrakeCommand,
    NodeIds,
    decode_encoder,
    decode_heartbeat,
    encode_brake_cmd,
)
from firmware_sim.emulator import Emulator
from firmware_sim.faults import (
    FaultConfig,
    FaultConfigError,
    FaultInjector,
    LinkFaults,
    RebootFaults,
    load_faults,
)

IDS = NodeIds()


def within(count: int, n: int, p: float, sigmas: float = 5.0) -> bool:
    """Binomial(n, p) count within ``sigmas`` standard deviations of n·p."""
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p)) + 1


def msg(i: int) -> can.Message:
    return can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes([i & 0xFF] * 8))


def test_link_rates_are_near_the_configured_values() -> None:
    cfg = FaultConfig(seed=7, tx=LinkFaults(drop=0.1, duplicate=0.05, corrupt=0.02))
    inj = FaultInjector(cfg)
    n = 20_000
    delivered = flipped = 0
    for i in range(n):
        orig = msg(i)
        out = inj.outgoing(orig, 0.0)
        delivered += len(out)
        for m in out:
            diff = sum(bin(a ^ b).count("1") for a, b in zip(m.data, orig.data, strict=True))
            assert diff in (0, 1)  # a corrupted frame has exactly one bit flipped
            flipped += diff
    st = inj.tx.stats
    assert st.frames == n
    assert within(st.dropped, n, 0.1)
    kept = n - st.dropped
    assert within(st.duplicated, kept, 0.05)
    assert within(st.corrupted, kept, 0.02)
    assert delivered == kept + st.duplicated
    # the copy of a corrupted frame is corrupted too: one flipped bit per corrupted frame, or two
    assert st.corrupted <= flipped <= 2 * st.corrupted


def test_same_seed_same_faults_other_seed_other_faults() -> None:
    def pattern(seed: int) -> list[int]:
        inj = FaultInjector(FaultConfig(seed=seed, rx=LinkFaults(drop=0.3)))
        return [len(inj.incoming(msg(i), 0.0)) for i in range(200)]

    assert pattern(1) == pattern(1)
    assert pattern(1) != pattern(2)


def run_lockstep(dev, host, cfg: FaultConfig, n: int, boot: int = 1) -> tuple[Emulator, list[can.Message]]:
    emu = Emulator(dev, 1, lockstep_timeout=0.0, faults=cfg, boot_samples=boot)
    emu.begin()
    got: list[can.Message] = []
    for i in range(n):
        host.send(can.Message(arbitration_id=IDS.brake_cmd, is_extended_id=False,
                              data=encode_brake_cmd(BrakeCommand((0.05, 0.05, 0.05), i & 0xFF))))
        emu.run_for(1)
        while (m := host.recv(0)) is not None:
            got.append((i, m))
    return emu, got


def test_corrupted_commands_are_rejected_by_the_checksum(bus_pair) -> None:
    dev, host = bus_pair
    n = 2000
    emu, _ = run_lockstep(dev, host, FaultConfig(seed=3, rx=LinkFaults(corrupt=0.1)), n)
    st = emu.faults.rx.stats
    assert within(st.corrupted, n, 0.1)
    # CRC-8 catches every single-bit error; the next good frame is still fresh (counter +2)
    assert emu.brake.rejected == {"dlc": 0, "checksum": st.corrupted, "range": 0, "stale": 0}
    assert emu.brake.accepted == n - st.corrupted - emu.brake.ignored
    assert emu.brake.trips == 0


def test_duplicates_are_rejected_as_stale_and_drops_counted(bus_pair) -> None:
    dev, host = bus_pair
    n = 2000
    cfg = FaultConfig(seed=4, rx=LinkFaults(drop=0.05, duplicate=0.05))
    emu, _ = run_lockstep(dev, host, cfg, n)
    st = emu.faults.rx.stats
    assert within(st.dropped, n, 0.05) and within(st.duplicated, n - st.dropped, 0.05)
    # every copy is stale, except one that arrives while the node boots (ignored instead)
    assert st.duplicated - 1 <= emu.brake.rejected["stale"] <= st.duplicated
    b = emu.brake
    assert b.rejected["stale"] + b.accepted + b.ignored == n - st.dropped + st.duplicated
    assert emu.brake.rejected["checksum"] == 0


def test_tx_drop_rate_seen_by_the_host(bus_pair) -> None:
    dev, host = bus_pair
    n = 2000
    emu, got = run_lockstep(dev, host, FaultConfig(seed=5, tx=LinkFaults(drop=0.2)), n)
    enc = [decode_encoder(bytes(m.data)).counter for _, m in got if m.arbitration_id == IDS.encoder]
    st = emu.faults.tx.stats
    assert within(st.dropped, st.frames, 0.2)
    assert within((n + 1) - len(enc), n + 1, 0.2)  # samples 0..n were sent


def test_tx_delay_in_device_time(bus_pair) -> None:
    dev, host = bus_pair
    emu, got = run_lockstep(dev, host, FaultConfig(tx=LinkFaults(delay=0.0025)), 50)
    # sample j goes out at t_j and is released by the first tick with t_k ≥ t_j + 2.5 ms: k = j + 3
    # (the host reads after its step i, which ran tick k = i)
    enc = [(i, decode_encoder(bytes(m.data)).counter) for i, m in got if m.arbitration_id == IDS.encoder]
    assert len(enc) == 50 - 3 and all(i - c == 3 for i, c in enc)
    assert emu.faults.tx.stats.delayed == emu.faults.tx.stats.frames


def test_reboot_is_visible_in_heartbeats_and_counters(bus_pair) -> None:
    dev, host = bus_pair
    cfg = FaultConfig(reboot=RebootFaults(at=(0.3,), node="both"))
    emu, got = run_lockstep(dev, host, cfg, 600, boot=5)
    hb = [(i, m.arbitration_id, decode_heartbeat(bytes(m.data)).state) for i, m in got
          if m.arbitration_id in (IDS.heartbeat_encoder, IDS.heartbeat_brake)]
    for node in (IDS.heartbeat_encoder, IDS.heartbeat_brake):
        states = [s for _, a, s in hb if a == node]
        # BOOT → OPERATIONAL, then BOOT again (the reboot) → OPERATIONAL
        collapsed = [s for s, _ in itertools.groupby(states)]
        assert collapsed == [NODE_BOOT, NODE_OPERATIONAL, NODE_BOOT, NODE_OPERATIONAL], (node, collapsed)
        assert [i for i, a, s in hb if a == node and s == NODE_BOOT] == [0, 300]
    enc = [(i, decode_encoder(bytes(m.data))) for i, m in got if m.arbitration_id == IDS.encoder]
    after = [s for i, s in enc if i >= 300]
    assert after[0].counter == 0 and after[0].status & ENC_STATUS_REBOOT  # counter restarts
    assert [s.counter for s in after[:8]] == list(range(8))
    assert emu.encoder.reboots == 1 and emu.brake.reboots == 1
    cur = emu.truth()["currents"]
    assert (cur[300:305] == 0).all() and (cur[305:] > 0).all()  # boot: ignored, then applied again


def test_config_from_dict_and_toml(tmp_path) -> None:
    text = """
seed = 9
[tx]
drop = 0.01
jitter = 0.0002
[rx]
corrupt = 0.5
[reboot]
at = [2.0, 1.0]
node = "encoder"
[glitch]
rate = 0.001
counts = 12
flagged = false
"""
    p = tmp_path / "f.toml"
    p.write_text(text)
    cfg = load_faults(p)
    assert cfg.seed == 9 and cfg.tx == LinkFaults(drop=0.01, jitter=0.0002)
    assert cfg.rx.corrupt == 0.5 and cfg.reboot.at == (1.0, 2.0) and cfg.reboot.node == "encoder"
    assert cfg.glitch.counts == 12 and cfg.glitch.flagged is False


@pytest.mark.parametrize("d, key", [
    ({"tx": {"drp": 0.1}}, "tx.drp"),
    ({"rx": {"drop": 1.5}}, "rx.drop"),
    ({"tx": {"delay": -1}}, "tx.delay"),
    ({"reboot": {"node": "motor"}}, "reboot.node"),
    ({"glitch": {"counts": 0}}, "glitch.counts"),
    ({"seed": "x"}, "seed"),
    ({"bogus": 1}, "faults.bogus"),
])
def test_bad_config_names_the_key(d, key) -> None:
    with pytest.raises(FaultConfigError, match=key.replace(".", r"\.")):
        FaultConfig.from_dict(d)
