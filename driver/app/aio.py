"""The asyncio flavour of the app client: the same calls as ``driver.app.client``, awaited.

::

    import asyncio
    from driver.app import connect_async

    async def main():
        async with await connect_async("127.0.0.1", 29537) as dev:
            await dev.set_scene(type="viscous", b=5.0)
            async for s in dev.states(200):
                print(s.t, s.F_hat)

    asyncio.run(main())
"""

from __future__ import annotations

import asyncio
import itertools
import json
from collections import deque
from collections.abc import AsyncIterator, Sequence

from websockets.asyncio.client import connect as ws_connect
from websockets.exceptions import ConnectionClosed

from .client import DEFAULT_PORT, AppError, State, _Inbox, ws_url


class AsyncDevice(_Inbox):
    """A connected app on an asyncio loop; made by :func:`connect_async`."""

    def __init__(self, ws, hello: dict, timeout: float) -> None:
        self.ws = ws
        self.hello = hello
        self.timeout = timeout
        self.errors: deque[dict] = deque(maxlen=100)
        self.stats: dict | None = None
        self._state: State | None = None
        self._seq = 0
        self._rate: float | None = None
        self._ids = itertools.count(1)
        self._answers: dict[str, asyncio.Future] = {}
        self._changed = asyncio.Condition()
        self._reader = asyncio.create_task(self._read())

    async def _read(self) -> None:
        try:
            async for raw in self.ws:
                msg = json.loads(raw)
                self._take(msg)
                fut = self._answers.pop(msg.get("id"), None) if isinstance(msg.get("id"), str) else None
                if fut is not None and not fut.done():
                    fut.set_result(msg)
                async with self._changed:
                    self._changed.notify_all()
        except ConnectionClosed:
            pass
        finally:
            for fut in self._answers.values():
                if not fut.done():
                    fut.set_exception(ConnectionError("the endpoint closed the connection"))
            async with self._changed:
                self._changed.notify_all()

    async def send(self, msg: dict) -> None:
        await self.ws.send(json.dumps(msg, allow_nan=False))  # NaN/inf: ValueError, not JSON

    async def _call(self, msg: dict) -> dict:
        mid = f"aio{next(self._ids)}"
        fut = asyncio.get_running_loop().create_future()
        self._answers[mid] = fut
        await self.send({**msg, "id": mid})
        ans = await asyncio.wait_for(fut, self.timeout)
        if ans.get("type") == "error" and not ans.get("applied"):
            raise AppError(ans["message"])
        return ans

    async def _next(self, seen: int) -> State:
        async with self._changed:
            await asyncio.wait_for(self._changed.wait_for(lambda: self._seq > seen or self._reader.done()),
                                   self.timeout)
        if self._seq <= seen:
            raise ConnectionError("the endpoint closed the connection")
        return self._state  # type: ignore[return-value]

    async def subscribe(self, rate: float) -> None:
        await self._call({"type": "subscribe", "rate": rate})
        self._rate = rate

    async def state(self) -> State:
        """The newest state (subscribes at 100 Hz first if not subscribed)."""
        if self._rate is None:
            await self.subscribe(100.0)
        if self._state is not None:
            return self._state
        return await self._next(self._seq)

    async def states(self, rate: float = 100.0) -> AsyncIterator[State]:
        if self._rate != rate:
            await self.subscribe(rate)
        seen = self._seq
        while True:
            s = await self._next(seen)
            seen = self._seq
            yield s

    async def set_force(self, force: Sequence[float]) -> None:
        f = [float(v) for v in force]
        if len(f) != 3:
            raise ValueError(f"set_force: expected 3 numbers [N], got {len(f)}")
        await self.send({"type": "set_force", "force": f})

    async def set_scene(self, scene: dict | None = None, /, **kw) -> None:
        await self._call({"type": "set_scene", "scene": {**(scene or {}), **kw}})

    async def set_stale_limit(self, seconds: float) -> None:
        await self._call({"type": "set_stale_limit", "stale_limit": seconds})

    async def release(self) -> None:
        await self._call({"type": "release"})

    async def close(self) -> None:
        await self.ws.close()
        await asyncio.gather(self._reader, return_exceptions=True)

    async def __aenter__(self) -> AsyncDevice:
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()


async def connect_async(host: str = "127.0.0.1", port: int = DEFAULT_PORT, token: str | None = None, *,
                        timeout: float = 5.0) -> AsyncDevice:
    """Connect on the running asyncio loop; no proxy is ever used."""
    ws = await ws_connect(ws_url(host, port, token), open_timeout=timeout, proxy=None, compression=None,
                          max_size=1 << 20)
    hello = json.loads(await asyncio.wait_for(ws.recv(), timeout))
    if hello.get("type") != "hello":
        await ws.close()
        raise AppError(f"expected a hello message first, got {hello!r}")
    return AsyncDevice(ws, hello, timeout)


__all__ = ["AsyncDevice", "connect_async"]
