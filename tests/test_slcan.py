"""The emulator as an slcan (Lawicel) adapter on a pty, driven by python-can's stock slcan client."""

from __future__ import annotations

import os
import time

import can
import pytest
import serial

from driver.protocol import BrakeCommand, NodeIds, decode_encoder, encode_brake_cmd
from firmware_sim.emulator import Emulator
from firmware_sim.slcan_pty import SlcanPtyBus, decode_frame, encode_frame

IDS = NodeIds()


@pytest.fixture
def adapter():
    bus = SlcanPtyBus()
    yield bus
    bus.shutdown()


def test_round_trip_host_commands_emulator_answers(adapter) -> None:
    emu = Emulator(adapter, 1, clock="lockstep", lockstep_timeout=5.0, boot_samples=3)
    emu.start()
    host = can.Bus(interface="slcan", channel=adapter.path, sleep_after_open=0, bitrate=1_000_000)
    try:
        assert host.get_version(2.0) == (10, 13)
        counters = []
        n = 60
        for i in range(n):
            host.send(can.Message(arbitration_id=IDS.brake_cmd, is_extended_id=False,
                                  data=encode_brake_cmd(BrakeCommand((0.05, 0.05, 0.05), i))))
            end = time.monotonic() + 5.0
            while True:  # each command releases exactly one ENCODER sample
                m = host.recv(max(0.0, end - time.monotonic()))
                assert m is not None, f"no ENCODER frame after command {i}"
                if m.arbitration_id == IDS.encoder:
                    counters.append(decode_encoder(bytes(m.data)).counter)
                    break
    finally:
        host.shutdown()
        emu.stop()
    assert emu.thread_error is None
    # sample 0 went out before the host opened the channel (a closed adapter drops traffic)
    assert counters == list(range(1, n + 1))
    assert adapter.bitrate_code == "S8" and adapter.errors == 0
    b = emu.brake
    assert b.ignored == 3 and b.accepted == n - 3 and b.rejected_total == 0
    assert emu.truth()["currents"][-1] == pytest.approx((0.05, 0.05, 0.05), abs=1e-4)


def test_lawicel_commands_over_the_pty(adapter) -> None:
    port = serial.serial_for_url(adapter.path, timeout=0.5)
    got: list[can.Message] = []

    def ask(cmd: bytes) -> bytes:
        port.write(cmd + b"\r")
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            m = adapter.recv(0.01)  # the adapter works when the device side polls its bus
            if m is not None:
                got.append(m)
            if port.in_waiting:
                time.sleep(0.01)
                return port.read(port.in_waiting)
        raise AssertionError(f"no answer to {cmd!r}")

    try:
        assert ask(b"V") == b"V1013\r"
        assert ask(b"N") == b"NEMU1\r"
        assert ask(b"S6") == b"\r"
        assert ask(b"S9") == b"\a"  # not a Lawicel bitrate code
        assert ask(b"s031C") == b"\r"
        assert ask(b"t1230") == b"\a"  # closed: cannot transmit
        assert ask(b"O") == b"\r"
        assert ask(b"S8") == b"\a"  # no bitrate change while open
        assert ask(b"t10021122") == b"z\r"
        assert ask(b"T1ABCDEF03010203") == b"Z\r"
        assert ask(b"r7FF0") == b"z\r"
        assert ask(b"d1008" + b"00" * 8) == b"\a"  # CAN FD: not this device
        assert ask(b"t1003AA") == b"\a"  # DLC 3 with one byte of data
        while (m := adapter.recv(0.05)) is not None:
            got.append(m)
        assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, bytes(m.data)) for m in got] == [
            (0x100, False, False, b"\x11\x22"), (0x1ABCDEF0, True, False, b"\x01\x02\x03"),
            (0x7FF, False, True, b"")]
        adapter.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\xde\xad"))
        time.sleep(0.05)
        assert port.read(port.in_waiting) == b"t1012DEAD\r"
        assert ask(b"C") == b"\r"
        adapter.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01"))
        time.sleep(0.05)
        assert port.in_waiting == 0  # closed: bus traffic is not forwarded
    finally:
        port.close()


@pytest.mark.parametrize("msg", [
    can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(range(8))),
    can.Message(arbitration_id=0x000, is_extended_id=False, data=b""),
    can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, data=b"\x00\xff"),
    can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4),
])
def test_frame_text_round_trip(msg: can.Message) -> None:
    text = encode_frame(msg)
    assert text.endswith(b"\r")
    back = decode_frame(text[:-1].decode())
    assert back is not None and back.equals(msg, timestamp_delta=None)


def test_link_and_shutdown(tmp_path) -> None:
    link = tmp_path / "ttyEMU"
    bus = SlcanPtyBus(link=link)
    assert os.path.realpath(link) == os.path.realpath(bus.path)
    bus.shutdown()
    assert not link.exists() and not link.is_symlink()
