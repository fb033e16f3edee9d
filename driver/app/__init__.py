"""Applications drive the device: the daemon's app endpoint and its Python client.

``connect(host, port, token=None)`` (blocking) and ``connect_async(...)`` (asyncio) return a
device object: ``state()``, ``states(rate)``, ``set_force(f)``, ``set_scene(...)``, ``release()``;
docs/app.md has the message contract. The endpoint itself is ``driver.app.server.AppServer``
(imported only by the daemon's side: a client needs none of it).
"""

from .aio import AsyncDevice, connect_async
from .client import DEFAULT_PORT, AppError, Device, State, connect

__all__ = ["AppError", "AsyncDevice", "DEFAULT_PORT", "Device", "State", "connect", "connect_async"]
