"""Fixtures for the `socketcan` tests: buses on the real SocketCAN channel (vcan0 by default).

The marker's skip (no SocketCAN here) lives in tests/conftest.py; these fixtures only run when the
channel works. Every bus is opened through the project's transport (``driver.bus.transport.open_bus``),
the path users take with ``--interface socketcan --channel vcan0``. The HIL kit's fixtures
(``hil_device``, ``hil_daemon``, plugin tools.hil) use the socketcan transport here, whatever the
session's ``--hil-interface`` says: ``hil_options`` is overridden for this directory.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from driver.bus.transport import open_bus
from tools.hil.device import HilOptions

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def channel() -> str:
    return HilOptions(interface="socketcan").socketcan_channel  # vcan0 or $HAPTICS_SOCKETCAN_CHANNEL


@pytest.fixture(scope="session")
def hil_options(channel: str) -> HilOptions:
    # lockstep waits never expire, even ~11x slower inside the emulated CI guest
    return HilOptions(interface="socketcan", channel=channel, timeout=60.0)


@pytest.fixture
def socketcan_bus(channel: str) -> Iterator[Callable[..., can.BusABC]]:
    """Factory: ``socketcan_bus(can_filters=...)`` opens one more socket on the channel (closed after)."""
    opened: list[can.BusABC] = []

    def make(**kw) -> can.BusABC:
        bus = open_bus(None, interface="socketcan", channel=channel, **kw)
        opened.append(bus)
        return bus

    yield make
    for bus in opened:
        bus.shutdown()


@pytest.fixture(scope="session")
def subprocess_env() -> dict[str, str]:
    """Environment for the client processes: unbuffered output (lines are read as they come)."""
    return {**os.environ, "PYTHONUNBUFFERED": "1"}
