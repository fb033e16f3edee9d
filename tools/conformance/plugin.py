"""``pytest --hil-interface virtual|hub|socketcan --hil-conformance``: the conformance rules as test
items, one per rule, against the HIL kit's emulator on that interface (``--hil-conformance-faults
F.toml``: with a non-conforming firmware) or, with ``--hil-conformance-external``, against the device
already on the SocketCAN channel (``--hil-channel``). The session runs the kit once; each item
reports its rule."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import can
import pytest

if TYPE_CHECKING:
    from tools.hil.device import HilOptions

MODULE = Path(__file__).with_name("pytest_check.py")


def add_options(group: pytest.OptionGroup) -> None:
    group.addoption("--hil-conformance", action="store_true",
                    help="add the protocol conformance rules (tools/conformance) as test items")
    group.addoption("--hil-conformance-faults", metavar="F.toml", default=None,
                    help="with --hil-conformance: the emulator's fault file (its [firmware] section)")
    group.addoption("--hil-conformance-external", action="store_true",
                    help="with --hil-conformance: test the device already on the SocketCAN channel")
    group.addoption("--hil-node-base", default="0x100", metavar="ID",
                    help="with --hil-conformance: the device's node base (default 0x100)")


def collect(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    if not config.getoption("hil_conformance"):
        return
    module = pytest.Module.from_parent(session, path=MODULE)
    items.extend(session.genitems(module))


def session_results(config: pytest.Config) -> dict:
    from tools.hil.device import HilOptions, HilUnavailable

    opts = HilOptions(interface=config.getoption("hil_interface"), channel=config.getoption("hil_channel"),
                      timeout=config.getoption("hil_timeout"))
    try:
        return results_for(opts, faults=config.getoption("hil_conformance_faults"),
                           external=config.getoption("hil_conformance_external"),
                           node_base=int(config.getoption("hil_node_base"), 0))
    except HilUnavailable as err:
        pytest.skip(str(err))


def results_for(opts: HilOptions, *, faults: str | os.PathLike | None = None, external: bool = False,
                node_base: int = 0x100) -> dict:
    """{rule id: Result} of one session on the HIL transport ``opts`` (a ``HilOptions``)."""
    from tools.conformance.runner import check
    from tools.hil.device import HilUnavailable, socketcan_unavailable

    kw = {"node_base": node_base, "faults": faults, "timeout": opts.timeout}
    if opts.interface == "socketcan":
        reason = socketcan_unavailable(opts.socketcan_channel)
        if reason is not None:
            raise HilUnavailable(reason)
        from driver.bus.transport import open_bus

        def sock() -> can.BusABC:
            return open_bus(None, interface="socketcan", channel=opts.socketcan_channel)

        results, _ = check(sock, "external" if external else "emulate", **kw)
    elif external:
        raise pytest.UsageError("--hil-conformance-external needs --hil-interface socketcan (a real channel)")
    elif opts.interface == "hub":
        from driver.bus.hub import Hub
        from driver.bus.transport import open_bus

        hub = Hub(port=0, channel=opts.channel or "vcan0").start()
        try:
            args = ["--interface", "socketcand", "--port", str(hub.port), "--channel", hub.channel]

            def bus() -> can.BusABC:
                return open_bus(None, interface="socketcand", port=hub.port, channel=hub.channel)

            results, _ = check(bus, "emulate-process", bus_args=args, **kw)
        finally:
            hub.stop()
    else:
        chan = opts.channel or f"conformance-{os.getpid()}"
        results, _ = check(lambda: can.Bus(interface="virtual", channel=chan), "emulate", **kw)
    return {r.rule: r for r in results}
