import itertools
import os
import socket

# the `haptics` processes tests start run unplaced (no pinning, no SCHED_FIFO, no spinning
# emulator) unless a test asks: see driver/bus/placement.py and tests/test_placement.py
os.environ.setdefault("HAPTICS_PLACEMENT", "off")

import can
import numpy as np
import pytest

from estimator.kinematics import Kinematics
from estimator.params import PAPER


@pytest.fixture(scope="session")
def kin() -> Kinematics:
    return Kinematics(PAPER)


_virtual_channels = itertools.count()


def virtual_pair(prefix: str = "test") -> tuple[can.BusABC, can.BusABC]:
    """Two ends (device, host) of a fresh python-can ``virtual`` channel of this process."""
    name = f"{prefix}-{next(_virtual_channels)}"
    return can.Bus(interface="virtual", channel=name), can.Bus(interface="virtual", channel=name)


@pytest.fixture
def bus_pair():
    """(device bus, host bus) on a fresh in-process virtual channel, shut down after the test."""
    dev, host = virtual_pair()
    yield dev, host
    dev.shutdown()
    host.shutdown()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (for an app endpoint)."""
    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        return so.getsockname()[1]


def random_reachable_poses(kin: Kinematics, n: int, seed: int = 0, margin: float = 0.1) -> np.ndarray:
    """n random positions in a box around home that are reachable and away from singularities."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x = rng.uniform([-0.06, -0.06, 0.075], [0.06, 0.06, 0.17])
        try:
            if kin.singularity_measure(x) > margin:
                out.append(x)
        except ValueError:
            continue
    return np.array(out)


# --- the `socketcan` marker: tests that need a real SocketCAN channel (see tests/socketcan/) ----------

SOCKETCAN_REQUIRED_ENV = "HAPTICS_SOCKETCAN_REQUIRED"  # "1": no SocketCAN is an error, not a skip (CI guest)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    marked = [item for item in items if item.get_closest_marker("socketcan")]
    if not marked:
        return
    from tools.hil.device import HilOptions, socketcan_unavailable  # the HIL kit's check, one for all

    reason = socketcan_unavailable(HilOptions(interface="socketcan").socketcan_channel)
    if reason is None:
        return
    if os.environ.get(SOCKETCAN_REQUIRED_ENV) == "1":
        raise pytest.UsageError(f"{SOCKETCAN_REQUIRED_ENV}=1 but {reason}")
    skip = pytest.mark.skip(reason=reason)
    for item in marked:
        item.add_marker(skip)
