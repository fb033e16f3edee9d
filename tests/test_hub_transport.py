"""driver.bus.transport: bus selection from the command line, python-can's config, and the hub default."""

from __future__ import annotations

import argparse
import socket
import time

import can
import pytest

from driver.bus import transport
from driver.bus.hub import Hub
from driver.protocol import NodeIds


@pytest.fixture(autouse=True)
def no_python_can_config(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    """Isolate from the machine's python-can config: no CAN_* variables, HOME without config files."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can.util, "CONFIG_FILES", ["~/.canrc"])
    monkeypatch.setattr(can, "rc", {})


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    transport.add_bus_args(p)
    return p.parse_args(argv)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_default_is_the_hub() -> None:
    cfg = transport.bus_config(parse([]))
    assert cfg["interface"] == "socketcand" and cfg["channel"] == "vcan0"
    assert (cfg["host"], cfg["port"], cfg["tcp_tune"]) == ("127.0.0.1", 29536, True)
    assert "bitrate" not in cfg


def test_environment_and_file_config_are_honoured(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from_file\n")
    assert transport.bus_config(parse([]))["channel"] == "from_file"
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from_env")
    cfg = transport.bus_config(parse([]))
    assert (cfg["interface"], cfg["channel"]) == ("virtual", "from_env")
    cfg = transport.bus_config(parse(["--channel", "from_cli"]))  # the command line wins
    assert (cfg["interface"], cfg["channel"]) == ("virtual", "from_cli")


def test_per_interface_defaults() -> None:
    cfg = transport.bus_config(parse(["--interface", "slcan", "--channel", "/dev/pts/7"]))
    assert cfg["bitrate"] == 1_000_000 and cfg["sleep_after_open"] == 0
    cfg = transport.bus_config(parse(["--interface", "slcan", "--channel", "/dev/ttyACM0",
                                      "--bitrate", "500000"]))
    assert cfg["bitrate"] == 500_000 and "sleep_after_open" not in cfg
    cfg = transport.bus_config(parse(["--interface", "socketcand", "--port", "1234", "--host", "localhost"]))
    assert (cfg["host"], cfg["port"], cfg["channel"]) == ("localhost", 1234, "vcan0")
    assert transport.bus_config(parse(["--interface", "virtual"]))["channel"] == "vcan0"


def test_node_base_argument() -> None:
    assert transport.node_ids(parse([])) == NodeIds()
    assert transport.node_ids(parse(["--node-base", "0x200"])).encoder == 0x201
    with pytest.raises(SystemExit):
        parse(["--node-base", "zz"])
    with pytest.raises(ValueError, match="multiple of 0x10"):
        transport.node_ids(parse(["--node-base", "0x123"]))


def test_virtual_buses_share_a_channel() -> None:
    a = transport.open_bus(parse(["--interface", "virtual", "--channel", "t_transport"]))
    b = transport.open_bus(interface="virtual", channel="t_transport")
    try:
        a.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01"))
        msg = b.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x101
    finally:
        a.shutdown()
        b.shutdown()


def test_no_hub_fails_fast_with_advice() -> None:
    port = free_port()
    t0 = time.monotonic()
    with pytest.raises(transport.BusOpenError) as e:
        transport.open_bus(parse(["--port", str(port)]))
    assert time.monotonic() - t0 < 5  # not python-can's 10 s retry loop
    text = str(e.value)
    assert f"127.0.0.1:{port}" in text and "haptics hub" in text and "interface=socketcand" in text


def test_start_hub_in_process() -> None:
    port = free_port()
    a = transport.open_bus(parse(["--port", str(port), "--start-hub"]))
    b = transport.open_bus(parse(["--port", str(port)]))  # second client finds the hub running
    try:
        time.sleep(0.25)  # the hub's join delay (frames would be held, not lost, anyway)
        b.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\xaa\xbb"))
        msg = a.recv(2.0)
        assert msg is not None and msg.arbitration_id == 0x7FF and bytes(msg.data) == b"\xaa\xbb"
    finally:
        a.shutdown()
        b.shutdown()
        for hub in transport._started_hubs:
            hub.stop()
        transport._started_hubs.clear()


def test_with_running_hub_and_bad_names() -> None:
    with Hub(port=0) as hub:
        bus = transport.open_bus(interface="socketcand", port=hub.port)
        bus.shutdown()
        with pytest.raises(transport.BusOpenError, match="channel=can9"):
            transport.open_bus(interface="socketcand", port=hub.port, channel="can9")
    with pytest.raises(transport.BusOpenError, match="nosuchbus"):
        transport.open_bus(parse(["--interface", "nosuchbus"]))
