"""Found by the fault campaign's fuzz: one heartbeat naming an incompatible firmware (heartbeats carry
no checksum) raised FirmwareError out of the frame handler and stopped the daemon mid-run. An
identified node's incompatible claim is now counted and ignored until FW_CONFIRM in a row agree."""

from __future__ import annotations

import can
import pytest

from driver.client import FW_CONFIRM, DeviceClient, FirmwareError
from driver.protocol import NODE_BOOT, NODE_OPERATIONAL, Heartbeat, NodeIds, encode_heartbeat

IDS = NodeIds()


def hb(fw: tuple[int, int, int], state: int = NODE_OPERATIONAL, aid: int = IDS.heartbeat_brake) \
        -> can.Message:
    data = encode_heartbeat(Heartbeat(state, fw, 0))
    return can.Message(arbitration_id=aid, is_extended_id=False, data=data)


@pytest.fixture
def client():
    bus = can.Bus(interface="virtual", channel="fw-claims")
    c = DeviceClient(bus, firmware=(0, 1, 0))
    c.handle(hb((0, 1, 0)))  # identified
    yield c
    bus.shutdown()


def test_one_incompatible_heartbeat_of_an_identified_node_is_counted_and_ignored(client) -> None:
    node = client.nodes["brake"]
    before = node.heartbeats
    client.handle(hb((7, 3, 1), state=NODE_BOOT))  # would also have counted as a reboot
    assert client.bad_frames == 1
    assert node.fw == (0, 1, 0) and node.state == NODE_OPERATIONAL and node.heartbeats == before
    assert client.reboots == 0


def test_claims_that_do_not_agree_or_are_interrupted_never_raise(client) -> None:
    n = 0
    for _ in range(50):
        for _i in range(FW_CONFIRM - 1):  # the same claim, one short of the confirmation
            client.handle(hb((1, 0, 0)))
            n += 1
        client.handle(hb((0, 1, 0)))  # a good heartbeat resets the run
    for i in range(3 * FW_CONFIRM):  # different claims in a row
        client.handle(hb((2, i, 0)))
        n += 1
    assert client.bad_frames == n and client.nodes["brake"].fw == (0, 1, 0)


def test_a_confirmed_firmware_change_is_refused(client) -> None:
    for _ in range(FW_CONFIRM - 1):
        client.handle(hb((0, 0, 9), state=NODE_BOOT))
    with pytest.raises(FirmwareError, match=r"brake node \(0x109\) runs firmware 0\.0\.9"):
        client.handle(hb((0, 0, 9), state=NODE_BOOT))


def test_before_identification_the_first_incompatible_heartbeat_still_raises() -> None:
    bus = can.Bus(interface="virtual", channel="fw-first")
    try:
        with pytest.raises(FirmwareError, match=r"encoder node .* runs firmware 1\.0\.0"):
            DeviceClient(bus).handle(hb((1, 0, 0), aid=IDS.heartbeat_encoder))
    finally:
        bus.shutdown()


# --- found by the delay spikes: after a gap, the first frame to arrive may be an OLD one ------------
def enc(counter: int) -> can.Message:
    from driver.protocol import EncoderSample, encode_encoder

    return can.Message(arbitration_id=IDS.encoder, is_extended_id=False,
                       data=encode_encoder(EncoderSample((4 * counter, 0, 0), counter & 0xFF, 0)))


def test_a_resync_does_not_take_an_old_frame_that_arrives_first_after_a_gap() -> None:
    bus = can.Bus(interface="virtual", channel="resync-old")
    try:
        c = DeviceClient(bus)
        for i in range(61):
            assert c.handle(enc(i))
        theta, k = c.theta, c.k
        c.resync()  # what the daemon does after its stale limit
        for old in (30, 31, 60):  # held back by a delay spike / a duplicate: behind sample 60
            assert not c.handle(enc(old))
        assert c.stale_frames == 3 and c.resyncs == 0 and c.theta == theta and c.k == k
        assert c.handle(enc(62))  # the first new one: accepted, as a resync
        assert c.counter == 62 and c.delta == 0 and c.resyncs == 1 and c.k == k + 2
    finally:
        bus.shutdown()


def test_after_a_gap_long_enough_to_lap_the_counter_any_counter_is_taken() -> None:
    import time

    bus = can.Bus(interface="virtual", channel="resync-lap")
    try:
        c = DeviceClient(bus, period=1e-4)  # 128 periods = 12.8 ms
        for i in range(61):
            c.handle(enc(i))
        time.sleep(0.03)
        c.resync()
        assert c.handle(enc(30))  # behind by the counter, but 300 periods passed: it may have lapped
        assert c.delta == 0 and c.resyncs == 1 and c.k - 60 >= 250
    finally:
        bus.shutdown()
