"""Hub protocol details, checked on raw TCP sockets and with python-can's stock socketcand client."""

from __future__ import annotations

import logging
import re
import socket
import threading
import time

import can
import pytest

from driver.bus.hub import Hub, ensure_hub, hub_is_listening

logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)
FRAME_RE = re.compile(rb"< frame ([0-9A-F]{3}|[0-9A-F]{8}) (\d+)\.(\d{6}) ([0-9A-F]*) >")


@pytest.fixture
def hub():
    h = Hub(port=0, join_delay=0.1).start()
    yield h
    h.stop()


class Raw:
    """A hand-written client, to see the exact bytes."""

    def __init__(self, port: int, rcvbuf: int | None = None) -> None:
        self.s = socket.socket()
        if rcvbuf:  # before connect, so the advertised window stays small
            self.s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.s.settimeout(2.0)
        self.s.connect(("127.0.0.1", port))
        self.buf = b""

    def read_msg(self, timeout: float = 2.0) -> bytes:
        self.s.settimeout(timeout)
        while b">" not in self.buf:
            chunk = self.s.recv(4096)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk
        end = self.buf.index(b">") + 1
        msg, self.buf = self.buf[:end], self.buf[end:]
        return msg.strip()

    def send(self, text: str) -> None:
        self.s.sendall(text.encode())

    def nothing_for(self, seconds: float) -> bool:
        try:
            self.read_msg(seconds)
        except TimeoutError:
            return True
        return False

    def join(self, channel: str = "vcan0") -> None:
        assert self.read_msg() == b"< hi >"
        self.send(f"< open {channel} >")
        assert self.read_msg() == b"< ok >"
        self.send("< rawmode >")
        assert self.read_msg() == b"< ok >"
        time.sleep(0.15)  # past the hub's join delay

    def close(self) -> None:
        self.s.close()


def test_binds_loopback_only(hub: Hub) -> None:
    assert hub._listener is not None
    assert hub._listener.getsockname()[0] == "127.0.0.1"
    assert hub_is_listening(hub.port)


def test_broadcast_to_others_not_sender(hub: Hub) -> None:
    a, b, c = Raw(hub.port), Raw(hub.port), Raw(hub.port)
    for x in (a, b, c):
        x.join()
    a.send("< send 123 3 1 a2 ff >< send 1ABCDEF0 0 >")
    for x in (b, c):
        m = FRAME_RE.fullmatch(x.read_msg())
        assert m and m.group(1) == b"123" and m.group(4) == b"01A2FF"
        assert abs(int(m.group(2)) + int(m.group(3)) / 1e6 - time.time()) < 5
        raw = x.read_msg()
        assert raw.startswith(b"< frame 1ABCDEF0 ") and raw.endswith(b"  >")  # DLC 0: empty data field
    assert a.nothing_for(0.2)  # no echo to the sender
    for x in (a, b, c):
        x.close()


def test_handshake_errors_and_commands(hub: Hub) -> None:
    r = Raw(hub.port)
    assert r.read_msg() == b"< hi >"
    r.send("< open can7 >")
    assert r.read_msg().startswith(b"< error could not open bus 'can7'")
    r.send("< echo >")
    assert r.read_msg() == b"< echo >"
    other = Raw(hub.port)
    other.join()
    r.send("< send 100 1 5 >")  # not opened yet: ignored, never forwarded
    r.send("< open vcan0 >")
    assert r.read_msg() == b"< ok >"
    r.send("< send 100 2 5 >")  # LEN disagrees with the bytes: ignored
    r.send("< send 100 9 1 2 3 4 5 6 7 8 9 >")  # more than 8 bytes: ignored
    r.send("< send 100 1 7 >")  # BCM mode may send; delivered to raw clients
    assert FRAME_RE.fullmatch(other.read_msg()).group(4) == b"07"
    assert other.nothing_for(0.1)
    assert hub.stats.bad_commands == 3
    # a bcmmode client receives nothing
    other.send("< bcmmode >")
    assert other.read_msg() == b"< ok >"
    r.send("< send 100 1 8 >")
    assert other.nothing_for(0.2)
    r.close()
    other.close()


def test_many_clients_join_while_traffic_flows(hub: Hub) -> None:
    """python-can compares one recv() with '< ok >': joining under load must never see a frame glued on."""
    blaster = Raw(hub.port)
    blaster.join()
    stop = threading.Event()

    def blast() -> None:
        while not stop.is_set():
            blaster.send("< send 101 8 1 2 3 4 5 6 7 8 >" * 20)
            time.sleep(0.0005)

    t = threading.Thread(target=blast, daemon=True)
    t.start()
    try:
        for _ in range(12):
            bus = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=hub.port,
                          tcp_tune=True)
            msg = bus.recv(timeout=2.0)
            assert msg is not None and msg.arbitration_id == 0x101 and bytes(msg.data) == bytes(range(1, 9))
            bus.shutdown()
    finally:
        stop.set()
        t.join()
        blaster.close()


def test_stock_client_round_trip_in_process(hub: Hub) -> None:
    a = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=hub.port, tcp_tune=True)
    b = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=hub.port)
    time.sleep(0.1)
    sent = [can.Message(arbitration_id=i % 0x800, is_extended_id=False, data=bytes([i % 256] * (i % 9)))
            for i in range(500)]
    for m in sent:
        a.send(m)
    got = [b.recv(timeout=2.0) for _ in sent]
    assert all(g is not None for g in got)
    for s, g in zip(sent, got, strict=True):
        assert g.equals(s, timestamp_delta=None, check_direction=False, check_channel=False)
    b.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\x00"))
    back = a.recv(timeout=2.0)
    assert back is not None and back.arbitration_id == 0x7FF
    assert b.recv(timeout=0.1) is None  # b does not get its own frame
    a.shutdown()
    b.shutdown()


def test_slow_reader_does_not_block_others(hub: Hub, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("driver.bus.hub.MAX_OUTBUF", 256_000)
    monkeypatch.setattr("driver.bus.hub.CLIENT_SNDBUF", 8192)  # else the kernel buffers megabytes first
    sender, sleeper, reader = Raw(hub.port), Raw(hub.port, rcvbuf=4096), Raw(hub.port)
    for x in (sender, sleeper, reader):
        x.join()
    n = 30000  # 1.2 MB of frames: far more than the sleeper's kernel buffers + MAX_OUTBUF
    counted = []
    progress = [0]

    def read_all() -> None:
        reader.s.settimeout(10.0)
        total = 0
        while total < n:  # count only: accumulating megabytes under the GIL would make this reader slow
            chunk = reader.s.recv(65536)
            if not chunk:
                break
            total += chunk.count(b">")
            progress[0] = total
        counted.append(total)

    t = threading.Thread(target=read_all, daemon=True)
    t.start()
    for i in range(n // 100):
        sender.send("< send 222 8 1 2 3 4 5 6 7 8 >" * 100)
        # paced by the reader (it shares the GIL with the hub and this loop): it stays within
        # ~100 kB of the sender, well inside MAX_OUTBUF, while the sleeper falls 1.2 MB behind
        end = time.monotonic() + 10.0
        while (i + 1) * 100 - progress[0] > 2500 and t.is_alive() and time.monotonic() < end:
            time.sleep(0.001)
    t.join(20)
    assert counted == [n]  # the reading client lost nothing
    assert hub.stats.dropped > 0  # the one that never reads had frames dropped; the hub did not stall
    for x in (sender, sleeper, reader):
        x.close()


def test_ensure_hub_reuses_running_hub(hub: Hub) -> None:
    assert ensure_hub(hub.port) is None
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    started = ensure_hub(free)
    try:
        assert started is not None and started.port == free and hub_is_listening(free)
    finally:
        assert started is not None
        started.stop()
    assert not hub_is_listening(free)


def test_port_in_use_error_names_port(hub: Hub) -> None:
    with pytest.raises(OSError, match=f"127.0.0.1:{hub.port}"):
        Hub(port=hub.port).bind()


def test_frames_during_join_are_held_then_delivered() -> None:
    with Hub(port=0, join_delay=0.3) as hub:
        sender = Raw(hub.port)
        sender.join()
        joiner = Raw(hub.port)
        assert joiner.read_msg() == b"< hi >"
        joiner.send("< open vcan0 >")
        assert joiner.read_msg() == b"< ok >"
        joiner.send("< rawmode >")
        assert joiner.read_msg() == b"< ok >"
        sender.send("< send 001 1 1 >< send 002 1 2 >< send 003 1 3 >")
        assert joiner.nothing_for(0.15)  # nothing glued onto the < ok >
        ids = [FRAME_RE.fullmatch(joiner.read_msg()).group(1) for _ in range(3)]
        assert ids == [b"001", b"002", b"003"]
        sender.close()
        joiner.close()
