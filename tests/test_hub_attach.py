"""A bus ON the hub (Hub.attach): the emulator's single-thread hub, against python-can's stock client."""

from __future__ import annotations

import logging
import threading
import time

import can
import pytest

from driver.bus.hub import Hub

logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)


@pytest.fixture
def attached():
    hub = Hub(port=0, join_delay=0.05)
    port_bus = hub.attach()
    client = None
    try:
        # python-can's constructor waits for the handshake answers the hub gives while it is served
        box: dict = {}
        t = threading.Thread(target=lambda: box.update(
            bus=can.Bus(interface="socketcand", host="127.0.0.1", port=hub.port, channel="vcan0")),
            daemon=True)
        t.start()
        end = time.monotonic() + 10.0
        while t.is_alive() and time.monotonic() < end:
            port_bus.recv(0.01)  # drives the hub (accept, handshake) in this thread
        t.join(1.0)
        assert not t.is_alive() and "bus" in box, "python-can's client did not get through the handshake"
        client = box["bus"]
        settle = time.monotonic() + 0.2  # past the join delay
        while time.monotonic() < settle:
            port_bus.recv(0.01)
        yield port_bus, client
    finally:
        if client is not None:
            client.shutdown()
        port_bus.shutdown()


def _recv_driving(port_bus, client, timeout: float = 2.0):
    """The client's next frame while this thread serves the hub through its port."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        port_bus.recv(0.0)
        m = client.recv(0.001)
        if m is not None:
            return m
    return None


def test_frames_cross_both_ways_and_are_not_echoed(attached) -> None:
    port_bus, client = attached
    sent = [can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes([1, 2, 3, 250])),
            can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b""),
            can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(range(8)))]
    for m in sent:
        port_bus.send(m)
    got = [_recv_driving(port_bus, client) for _ in sent]
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == \
        [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in sent]

    client.send(can.Message(arbitration_id=0x120, is_extended_id=False, data=bytes([9, 8, 7])))
    m = port_bus.recv(2.0)
    assert m is not None
    assert (m.arbitration_id, bytes(m.data), m.is_extended_id) == (0x120, b"\x09\x08\x07", False)
    assert port_bus.recv(0.05) is None  # its own frames never come back
    assert client.recv(0.05) is None  # nor the client's to the client


def test_receive_timeouts_are_not_rounded_up_to_milliseconds() -> None:
    # epoll rounds a timeout UP to whole ms: a 0.2 ms wait would take >= 1 ms every time, and an
    # emulator waiting until 0.4 ms before its deadline would always be late. The fastest of 20
    # waits is immune to the odd slow one on a noisy machine.
    hub = Hub(port=0)
    port_bus = hub.attach()
    try:
        best = float("inf")
        for _ in range(20):
            t = time.perf_counter()
            assert port_bus.recv(0.0002) is None
            best = min(best, time.perf_counter() - t)
        assert 0.0002 <= best < 0.0009
    finally:
        port_bus.shutdown()


def test_attach_refuses_a_hub_serving_in_its_own_thread() -> None:
    hub = Hub(port=0).start()
    try:
        with pytest.raises(RuntimeError, match="own thread"):
            hub.attach()
    finally:
        hub.stop()


def test_remote_and_long_frames_are_refused() -> None:
    hub = Hub(port=0)
    port_bus = hub.attach()
    try:
        with pytest.raises(can.CanOperationError, match="classical data frames"):
            port_bus.send(can.Message(arbitration_id=0x10, is_remote_frame=True, is_extended_id=False))
        with pytest.raises(can.CanOperationError, match="0..8 bytes"):
            port_bus.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes(12), check=False))
    finally:
        port_bus.shutdown()


def test_shutdown_twice_is_harmless_and_a_closed_hub_says_so() -> None:
    hub = Hub(port=0)
    port_bus = hub.attach()
    port_bus.shutdown()
    port_bus.shutdown()
    with pytest.raises(RuntimeError, match="closed"):
        hub.attach()
    with pytest.raises(can.CanOperationError, match="closed"):
        hub.serve_once(0.0)
