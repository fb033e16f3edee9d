"""Transport factory: any python-can interface by name, from the command line or python-can's own config.

Every bus-using subcommand calls :func:`add_bus_args` on its parser and :func:`open_bus` with the parsed
arguments. Where the bus comes from, first match wins per key:

1. the command line: ``--interface I --channel C [--bitrate B] [--host H] [--port P]``;
2. python-can's configuration (:func:`can.util.load_config`): ``CAN_INTERFACE`` / ``CAN_CHANNEL`` /
   ``CAN_BITRATE`` / ``CAN_CONFIG`` environment variables, ``~/.canrc``, ``~/.can``, ``/etc/can.conf``;
3. the built-in default: **python-can's ``socketcand`` client to the project's hub on
   127.0.0.1:29536, channel ``vcan0``**.

Why that default: it is the only transport that joins separate processes on every machine (no SocketCAN
needed) and it works unchanged with the stock python-can tools, so ``haptics hub`` in one terminal and
``haptics sim`` / the daemon / ``haptics log`` in others need no arguments at all. When no hub is
listening, :func:`open_bus` says so at once (instead of python-can's 10 s connect retry loop), or, with
``--start-hub`` / ``start_hub=True``, starts one inside the current process (it lives as long as the
process does), which is how a one-process demo can run without a separate hub. In one process,
``--interface virtual`` is the lightest choice (tests use it). On a Linux box with SocketCAN use
``--interface socketcan --channel vcan0`` (or ``can0``).

Defaults filled in per interface: ``socketcand`` host 127.0.0.1, port 29536, channel vcan0 and
``tcp_tune=True`` (its "incomplete message" warnings are silenced); ``virtual`` / ``socketcan`` channel
vcan0; hardware adapters (slcan, pcan, kvaser, ...) bitrate 1 Mbit/s, the protocol's; ``slcan`` on a pty
or socket URL ``sleep_after_open=0`` (the 2 s default is for adapters that reset on open).
"""

from __future__ import annotations

import argparse
import logging
import socket
from typing import TYPE_CHECKING, Any

import can

from driver.protocol import NodeIds

if TYPE_CHECKING:
    from driver.bus.hub import Hub

DEFAULT_INTERFACE = "socketcand"
DEFAULT_CHANNEL = "vcan0"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 29536
PROTOCOL_BITRATE = 1_000_000
#: software/kernel buses where a bitrate means nothing (or is set with `ip link`)
_NO_BITRATE = {"virtual", "socketcand", "socketcan", "udp_multicast", "remote", "serial"}

_started_hubs: list[Any] = []  # in-process hubs started by open_bus(start_hub=True); kept alive here


class BusOpenError(can.CanInitializationError):
    """The bus could not be opened; the message names the interface and channel."""


def parse_int(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r} (use 256 or 0x100)") from None


def add_bus_args(parser: argparse.ArgumentParser) -> None:
    """Add the standard CAN bus options (all default to None: python-can config, then the hub)."""
    g = parser.add_argument_group(
        "CAN bus", "omitted options come from python-can's config (CAN_INTERFACE, ~/.canrc, ...), "
        f"else the hub: socketcand {DEFAULT_CHANNEL}@{DEFAULT_HOST}:{DEFAULT_PORT}")
    g.add_argument("--interface", help="python-can interface: socketcand, virtual, socketcan, slcan, ...")
    g.add_argument("--channel", help=f"channel (default {DEFAULT_CHANNEL}; slcan: serial port or pty)")
    g.add_argument("--bitrate", type=int, help=f"bitrate for hardware adapters (default {PROTOCOL_BITRATE})")
    g.add_argument("--host", help=f"socketcand host (default {DEFAULT_HOST})")
    g.add_argument("--port", type=int, help=f"socketcand port (default {DEFAULT_PORT})")
    g.add_argument("--node-base", type=parse_int, default=None, metavar="ID",
                   help="CAN ID base of the device, a multiple of 0x10 (default 0x100)")
    g.add_argument("--start-hub", action="store_true",
                   help="socketcand on 127.0.0.1: start an in-process hub if none is listening")


def add_bus_command(sub, name: str, help: str, description: str | None) -> argparse.ArgumentParser:
    """A ``haptics`` subcommand that talks to a bus: its parser, with the standard bus options."""
    p = sub.add_parser(name, help=help, description=description,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_args(p)
    return p


def node_ids(args: argparse.Namespace | None = None) -> NodeIds:
    base = getattr(args, "node_base", None)
    return NodeIds() if base is None else NodeIds(base)


def _configured_anywhere() -> bool:
    """Does python-can's own config (env, files, can.rc) name an interface?"""
    sources = [can.rc, can.util.load_environment_config(), can.util.load_file_config()]
    return any(src.get("interface") or src.get("bustype") for src in sources)


def bus_config(args: argparse.Namespace | None = None, **overrides: Any) -> dict[str, Any]:
    """The keyword arguments :func:`open_bus` gives ``can.Bus`` (command line > config > defaults)."""
    given: dict[str, Any] = {}
    for key in ("interface", "channel", "bitrate", "host", "port"):
        value = getattr(args, key, None)
        if value is not None:
            given[key] = value
    given.update({k: v for k, v in overrides.items() if v is not None})
    if "interface" not in given and not _configured_anywhere():
        given["interface"] = DEFAULT_INTERFACE
    try:
        cfg = dict(can.util.load_config(config=given))
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError) as e:
        raise BusOpenError(f"bad CAN bus configuration {given or '(from python-can config)'}: {e}") from None
    cfg = {k: v for k, v in cfg.items() if v is not None}
    iface = cfg["interface"]
    if iface == "socketcand":
        cfg.setdefault("host", DEFAULT_HOST)
        cfg.setdefault("port", DEFAULT_PORT)
        cfg.setdefault("tcp_tune", True)
    if iface in ("socketcand", "socketcan", "virtual"):
        cfg.setdefault("channel", DEFAULT_CHANNEL)
    if iface not in _NO_BITRATE:
        cfg.setdefault("bitrate", PROTOCOL_BITRATE)
    if iface == "slcan" and str(cfg.get("channel", "")).startswith(("/dev/pts/", "socket://", "loop://")):
        cfg.setdefault("sleep_after_open", 0)
    return cfg


def describe(cfg: dict[str, Any]) -> str:
    """One line naming the bus, for messages."""
    text = f"interface={cfg.get('interface')} channel={cfg.get('channel')}"
    if cfg.get("interface") == "socketcand":
        text += f" host={cfg.get('host')} port={cfg.get('port')}"
    return text


def _hub_check(cfg: dict[str, Any], start_hub: bool, attach: bool = False) -> Hub | None:
    """None if a hub listens (or one was started in a thread); the bound hub to ``attach`` to."""
    host, port = cfg["host"], int(cfg["port"])
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return None
    except OSError as e:
        reason = e.strerror or str(e)
    if start_hub and host in ("127.0.0.1", "localhost"):
        from driver.bus.hub import Hub  # local import: the hub is only needed here

        hub = Hub(port=port, channel=str(cfg["channel"]))
        if attach:
            return hub.bind()
        _started_hubs.append(hub.start())
        return None
    raise BusOpenError(f"cannot open CAN bus {describe(cfg)}: nothing listens on {host}:{port} ({reason}). "
                       f"Start the hub with `haptics hub --port {port}` (or pass --start-hub), "
                       "or choose another bus with --interface/--channel.")


def open_bus(args: argparse.Namespace | None = None, *, start_hub: bool | None = None,
             attach: bool = False, **overrides: Any) -> can.BusABC:
    """Open the configured python-can bus; raises :class:`BusOpenError` with a clear message.

    ``attach`` (with ``start_hub``): a hub this call starts is driven by the returned bus in the
    caller's thread (:meth:`driver.bus.hub.Hub.attach`) instead of by a thread of its own — for the
    one process that IS the bus, the emulator; closing the bus closes the hub."""
    cfg = bus_config(args, **overrides)
    if start_hub is None:
        start_hub = bool(getattr(args, "start_hub", False))
    if cfg["interface"] == "socketcand":
        # python-can warns on every TCP read that ends mid-frame; harmless, and floods stderr at 1 kHz
        logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)
        hub = _hub_check(cfg, start_hub, attach)
        if hub is not None:
            return hub.attach()
    try:
        return can.Bus(**cfg)
    except Exception as e:  # python-can backends raise anything from OSError to their own errors
        raise BusOpenError(f"cannot open CAN bus {describe(cfg)}: {type(e).__name__}: {e}") from e
