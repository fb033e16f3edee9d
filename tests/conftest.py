import os
import socket

import numpy as np
import pytest

from estimator.kinematics import Kinematics
from estimator.params import PAPER


@pytest.fixture(scope="session")
def kin() -> Kinematics:
    return Kinematics(PAPER)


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

SOCKETCAN_ENV = "HAPTICS_SOCKETCAN_CHANNEL"  # channel to use (default vcan0)
SOCKETCAN_REQUIRED_ENV = "HAPTICS_SOCKETCAN_REQUIRED"  # "1": no SocketCAN is an error, not a skip (CI guest)


def socketcan_channel() -> str:
    return os.environ.get(SOCKETCAN_ENV) or "vcan0"


def socketcan_unavailable(channel: str) -> str | None:
    """Why SocketCAN channel ``channel`` cannot be used here, or None when it can."""
    if not hasattr(socket, "AF_CAN"):
        return "no SocketCAN in this Python/OS: socket.AF_CAN is missing (Linux only)"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as e:
        return f"no SocketCAN in this kernel: socket(AF_CAN, SOCK_RAW, CAN_RAW) failed: {e}"
    how = ("create it: `sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && "
           f"sudo ip link set up vcan0`, or name another channel in {SOCKETCAN_ENV}")
    try:
        s.bind((channel,))
    except OSError as e:
        return f"SocketCAN works but channel {channel!r} cannot be opened ({e}); {how}"
    finally:
        s.close()
    try:  # bind succeeds on a down interface; sending would then fail with ENETDOWN
        up = int(open(f"/sys/class/net/{channel}/flags").read(), 16) & 0x1
    except (OSError, ValueError):
        up = 1  # no sysfs: let the tests find out
    if not up:
        return f"SocketCAN channel {channel!r} is down: `sudo ip link set up {channel}`"
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    marked = [item for item in items if item.get_closest_marker("socketcan")]
    if not marked:
        return
    reason = socketcan_unavailable(socketcan_channel())
    if reason is None:
        return
    if os.environ.get(SOCKETCAN_REQUIRED_ENV) == "1":
        raise pytest.UsageError(f"{SOCKETCAN_REQUIRED_ENV}=1 but {reason}")
    skip = pytest.mark.skip(reason=reason)
    for item in marked:
        item.add_marker(skip)
