"""Device client vs a hand-driven peer on `virtual`: heartbeats, decode, counters, zero on close."""

from __future__ import annotations

import math
import time

import can
import pytest
from conftest import virtual_pair

from driver.client import DeviceClient, FirmwareError, NodeMissingError
from driver.protocol import (
    ENC_STATUS_GLITCH,
    ENC_STATUS_OK,
    ENC_STATUS_REBOOT,
    NODE_BOOT,
    NODE_OPERATIONAL,
    BrakeStatus,
    EncoderSample,
    Heartbeat,
    NodeIds,
    Truth,
    decode_brake_cmd,
    encode_brake_status,
    encode_encoder,
    encode_heartbeat,
    encode_truth,
)
from firmware_sim.encoder_node import quantise, to_wire

IDS = NodeIds()


def send(bus: can.BusABC, can_id: int, data: bytes) -> None:
    bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))


def heartbeat(bus, can_id, state=NODE_OPERATIONAL, fw=(0, 1, 0)) -> None:
    send(bus, can_id, encode_heartbeat(Heartbeat(state, fw, 0)))


def encoder(bus, counts, counter, status=ENC_STATUS_OK) -> None:
    send(bus, IDS.encoder, encode_encoder(EncoderSample(tuple(counts), counter & 0xFF, status)))


def brake_cmds(bus: can.BusABC) -> list:
    out = []
    while (m := bus.recv(0.05)) is not None:
        if m.arbitration_id == IDS.brake_cmd:
            out.append(decode_brake_cmd(bytes(m.data)))
    return out


def test_heartbeat_timeout_names_the_missing_node(bus_pair) -> None:
    dev, host = bus_pair
    heartbeat(dev, IDS.heartbeat_encoder)
    client = DeviceClient(host)
    t0 = time.monotonic()
    with pytest.raises(NodeMissingError) as e:
        client.wait_for_nodes(timeout=0.3)
    assert 0.25 < time.monotonic() - t0 < 3.0
    msg = str(e.value)
    assert "brake node" in msg and "0x109" in msg and "0.3 s" in msg
    assert "encoder node (0x108): OPERATIONAL, firmware 0.1.0" in msg  # what was heard
    heartbeat(dev, IDS.heartbeat_brake)
    nodes = client.wait_for_nodes(timeout=1.0)
    assert nodes["brake"].seen and nodes["brake"].fw == (0, 1, 0)


def test_nothing_heard_names_the_first_node_and_the_node_base(bus_pair) -> None:
    _, host = bus_pair
    with pytest.raises(NodeMissingError, match=r"encoder node \(CAN ID 0x118\).*node base 0x110"):
        DeviceClient(host, NodeIds(0x110)).wait_for_nodes(timeout=0.1)


@pytest.mark.parametrize("fw", [(1, 0, 0), (0, 0, 9)])
def test_incompatible_firmware_is_refused(bus_pair, fw) -> None:
    dev, host = bus_pair
    heartbeat(dev, IDS.heartbeat_brake, fw=fw)
    with pytest.raises(FirmwareError, match=r"brake node .*firmware " + r"\.".join(map(str, fw))):
        DeviceClient(host, firmware=(0, 1, 0)).wait_for_nodes(timeout=1.0)


def test_encoder_decode_is_the_offline_host_decode(bus_pair) -> None:
    dev, host = bus_pair
    client = DeviceClient(host, encoder_bits=14)
    theta = (0.3, -1.234, 2.9)
    lsb = 2 * math.pi / (1 << 14)
    encoder(dev, [to_wire(quantise(t, 14), 14) for t in theta], 0)
    assert client.wait_encoder(1.0)
    # independent: the quantiser floors, the host adds half a count -> within half an LSB
    for got, true in zip(client.theta, theta, strict=True):
        assert abs(got - true) <= lsb / 2 + 1e-12
    assert client.k == 0 and client.delta == 0


def test_counters_stale_duplicates_and_missed_frames(bus_pair) -> None:
    dev, host = bus_pair
    client = DeviceClient(host)
    seq = [250, 251, 251, 253, 252, 254, 255, 0, 2]  # a duplicate, one lost, one late, the wrap
    for c in seq:
        encoder(dev, (0, 0, 0), c)
    fresh = []
    while client.wait_encoder(0.1, latest=False):
        fresh.append((client.counter, client.k, client.delta))
    assert fresh == [(250, 0, 0), (251, 1, 1), (253, 3, 2), (254, 4, 1), (255, 5, 1), (0, 6, 1), (2, 8, 2)]
    assert client.stale_frames == 2  # the repeated 251 and the late 252


def test_a_flagged_glitch_keeps_the_time_but_not_the_angles(bus_pair) -> None:
    dev, host = bus_pair
    client = DeviceClient(host)
    encoder(dev, (400, 800, 1200), 0)
    encoder(dev, (400 + 64 * 4, 800, 1200), 1, ENC_STATUS_GLITCH)  # a jump the node knows is bad
    encoder(dev, (404, 800, 1200), 2)
    got = []
    while client.wait_encoder(0.1, latest=False):
        got.append((client.k, client.theta[0]))
    lsb = 2 * math.pi / (1 << 14)
    assert [k for k, _ in got] == [0, 1, 2] and client.glitches == 1
    assert got[1][1] == got[0][1] == pytest.approx(400 * 2 * math.pi / 65536 + lsb / 2)
    assert got[2][1] == pytest.approx(got[0][1] + lsb)


def test_a_backlog_collapses_to_its_newest_sample(bus_pair) -> None:
    dev, host = bus_pair
    client = DeviceClient(host)
    encoder(dev, (0, 0, 0), 10)
    assert client.wait_encoder(1.0) and (client.k, client.delta) == (0, 0)
    for c in range(11, 16):  # the host fell behind: five samples queued
        encoder(dev, (4 * c, 0, 0), c)
    time.sleep(0.01)
    assert client.wait_encoder(1.0)
    assert client.counter == 15 and client.k == 5 and client.delta == 5 and client.superseded == 4
    assert client.theta[0] == pytest.approx((60 + 2) * 2 * math.pi / 65536)  # the newest angle
    assert not client.wait_encoder(0.05)


def test_a_backlog_that_trickles_in_is_drained(bus_pair, monkeypatch) -> None:
    # a hub that buffered samples while the host started releases them faster than the device's
    # period; the schedule anchored at the first (late) one would take each for on time
    dev, host = bus_pair
    clock = FakeClock(monkeypatch)
    client = DeviceClient(host)
    encoder(dev, (0, 0, 0), 10)
    assert client.wait_encoder(1.0) and client.delta == 0
    c = 10
    for _ in range(5):  # each 60 µs host cycle, two more old samples have arrived
        clock.ns += 60_000
        for _ in range(2):
            c += 1
            encoder(dev, (4 * c, 0, 0), c)
        time.sleep(0.005)
        assert client.wait_encoder(1.0)
        assert client.counter == c  # acted on the newest, not on the one after the last
    assert client.superseded == 5
    clock.ns += 1_000_000  # then on the device's schedule again: nothing drained
    encoder(dev, (0, 0, 0), c + 1)
    send(dev, IDS.truth, encode_truth(Truth((1.0, 0.0, 0.0), c + 1)))
    time.sleep(0.005)
    assert client.wait_encoder(1.0) and client.delta == 1 and client.truth_frames == 0


class FakeClock:
    """perf_counter_ns for the client, advanced by the test: host cycles of exact length."""

    def __init__(self, monkeypatch) -> None:
        import driver.client as client_mod

        self.ns = 1_000_000_000
        monkeypatch.setattr(client_mod.time, "perf_counter_ns", lambda: self.ns)


def test_an_on_time_sample_leaves_the_frames_behind_it_for_after_the_cycle(bus_pair, monkeypatch) -> None:
    # the next sample on the device's schedule: no newer one can be queued, so the TRUTH and
    # status behind it are not parsed before the command goes out; nothing is lost either
    dev, host = bus_pair
    clock = FakeClock(monkeypatch)
    client = DeviceClient(host)
    encoder(dev, (0, 0, 0), 10)
    assert client.wait_encoder(1.0)
    clock.ns += 1_000_000
    encoder(dev, (4, 0, 0), 11)
    send(dev, IDS.truth, encode_truth(Truth((1.0, 0.0, 0.0), 11)))
    time.sleep(0.005)  # both queued when the host looks
    assert client.wait_encoder(1.0) and (client.counter, client.delta) == (11, 1)
    assert client.truth_frames == 0
    assert not client.wait_encoder(0.05)  # the next wait takes it
    assert client.truth_frames == 1 and client.truth[1] == 11


def test_a_steadily_slow_host_still_acts_on_the_newest_sample(bus_pair, monkeypatch) -> None:
    # the device sends one sample per ms; the host's cycle takes 1.3 ms. Every gap the host sees
    # is < 1.5 periods, yet one sample piles up every ~3 cycles: the schedule rule must notice
    dev, host = bus_pair
    clock = FakeClock(monkeypatch)
    t0 = clock.ns
    client = DeviceClient(host)
    sent, lags = 0, []
    for _ in range(150):
        while t0 + sent * 1_000_000 <= clock.ns:  # what the device has sent by now
            encoder(dev, (0, 0, 0), sent & 0xFF)
            sent += 1
        deadline = time.monotonic() + 1.0
        while not client.wait_encoder(0.05):  # the virtual bus delivers in its own time
            assert time.monotonic() < deadline
        lags.append(sent - 1 - client.k)  # samples between the newest sent and the one acted on
        clock.ns += 1_300_000
    assert max(lags[5:]) <= 1 and client.superseded > 0
    assert client.k == sent - 1 - lags[-1]


def test_a_drain_that_finds_nothing_re_anchors_the_schedule(bus_pair, monkeypatch) -> None:
    # a device whose clock runs 2 % slow: the arrivals drift off the nominal grid, a drain finds
    # nothing newer and the schedule follows the device, so on-time samples are not drained
    dev, host = bus_pair
    clock = FakeClock(monkeypatch)
    client = DeviceClient(host)
    drains = 0
    for c in range(200):
        encoder(dev, (0, 0, 0), c & 0xFF)
        send(dev, IDS.truth, encode_truth(Truth((0.0, 0.0, 0.0), c & 0xFF)))
        time.sleep(0.0005)
        before = client.truth_frames
        deadline = time.monotonic() + 1.0
        while not client.wait_encoder(0.05):
            assert time.monotonic() < deadline
        drains += client.truth_frames > before  # its TRUTH was taken before the cycle: a drain
        leftover = sum(1 for _ in iter(lambda: client.bus.recv(0.0), None))  # the cycle's tail
        assert leftover <= 1  # at most this sample's TRUTH, if no drain took it
        clock.ns += 1_020_000
    assert client.superseded == 0
    assert 1 <= drains <= 20  # once per ~25 samples (0.5 ms / 20 µs), not every sample


def test_reboot_is_noticed_and_resynchronises(bus_pair) -> None:
    dev, host = bus_pair
    client = DeviceClient(host)
    heartbeat(dev, IDS.heartbeat_encoder)
    for c in range(40, 45):
        encoder(dev, (0, 0, 0), c)
    heartbeat(dev, IDS.heartbeat_encoder, NODE_BOOT)  # the node restarts: BOOT, counter from 0
    encoder(dev, (0, 0, 0), 0, ENC_STATUS_REBOOT)
    encoder(dev, (0, 0, 0), 1, ENC_STATUS_REBOOT)
    steps = []
    while client.wait_encoder(0.1, latest=False):
        steps.append(client.delta)
    assert steps == [0, 1, 1, 1, 1, 0, 1]  # 0: a new start, the state must be re-initialised
    assert client.reboots == 1 and client.resyncs == 1


def test_status_and_truth_frames_are_tracked(bus_pair) -> None:
    dev, host = bus_pair
    client = DeviceClient(host)
    seen = []
    client.on_truth = lambda f, c: seen.append((f, c))
    send(dev, IDS.brake_status, encode_brake_status(BrakeStatus((0.1, 0.2, 0.0), 1, 1)))
    send(dev, IDS.truth, encode_truth(Truth((1.5, -2.0, 0.25), 7)))
    send(dev, IDS.encoder, b"\x00" * 5)  # a bad DLC is counted, not used
    for _ in range(3):
        client.poll(1.0)
    assert client.frames_rx == 3
    st = client.brake_status
    assert st.currents == pytest.approx((0.1, 0.2, 0.0)) and st.watchdog == 1
    assert seen == [((1.5, -2.0, 0.25), 7)] and client.bad_frames == 1


def test_commands_carry_counter_and_checksum_and_bad_currents_become_zero(bus_pair) -> None:
    dev, host = bus_pair
    client = DeviceClient(host)
    for i in range(300):
        client.send_brake((0.001 * (i % 100), 0.2, 0.0))
    client.send_brake((float("nan"), 0.1, 0.1))
    client.send_brake((-0.5, 0.1, 0.1))
    got = brake_cmds(dev)  # decode_brake_cmd checks the CRC
    assert [c.counter for c in got] == [i & 0xFF for i in range(302)]
    assert got[5].currents == pytest.approx((0.005, 0.2, 0.0))
    assert got[-1].currents == (0.0, 0.0, 0.0) and got[-2].currents == (0.0, 0.0, 0.0)
    assert client.bad_commands == 2


def test_close_always_leaves_the_brakes_at_zero_current(bus_pair) -> None:
    dev, host = bus_pair
    with pytest.raises(RuntimeError, match="boom"), DeviceClient(host) as client:
        client.send_brake((0.4, 0.4, 0.4))
        raise RuntimeError("boom")
    got = brake_cmds(dev)
    assert got[0].currents == pytest.approx((0.4, 0.4, 0.4))
    assert len(got) == 1 + client.zero_repeats and all(c.currents == (0.0, 0.0, 0.0) for c in got[1:])
    assert client.closed
    client.close()  # idempotent: nothing more sent
    assert brake_cmds(dev) == []


def test_close_shuts_down_an_owned_bus() -> None:
    peer, bus = virtual_pair("client")
    DeviceClient(bus, owns_bus=True).close()
    assert all(c.currents == (0.0, 0.0, 0.0) for c in brake_cmds(peer))
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))
    peer.shutdown()
