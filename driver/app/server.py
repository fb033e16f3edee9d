"""The app endpoint: a WebSocket (``ws://127.0.0.1:P/ws``) and the dashboard (``http://127.0.0.1:P/``),
served with ``websockets`` on asyncio in the endpoint's OWN PROCESS (driver/app/endpoint.py).

The 1 kHz loop never waits for it: commands reach the loop through the single-slot mailbox in
shared memory (driver/app/shared.py), read once per cycle; state leaves through the telemetry ring
the loop writes anyway, in the same shared memory (driver/app/state.py). After a row the loop
wakes this process only when a subscriber's next state is due (in device samples), so the sends
run in the cycle's slack. Each subscriber has at most one state message in flight: one that
cannot keep up gets the newest state when it can take one, never a queue (memory stays bounded
whatever a client does). ``link`` is the endpoint's view of the daemon (endpoint.Link).

Control: the first client to command (set_force, set_scene, release) holds it until it releases
or disconnects (a disconnect releases: brakes at zero); the others may read and get an error when
they command. A ``set_force`` older than the client's stale limit (default 0.1 s) is rendered as
zero desired force by the loop itself, so a crashed or hung app leaves the brakes released.
Every bad message is answered with ``{"type": "error", "message": ...}``; none is fatal.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from . import messages as m
from .http import Gate
from .mailbox import DEFAULT_STALE_LIMIT, FORCE, RELEASE, SCENE
from .state import StateView, finite, flag_status, state_message

log = logging.getLogger("driver.app")
MAX_MESSAGE = 64 * 1024  # bytes; a longer message closes the connection (1009)


@dataclass(eq=False)
class _Client:
    ws: ServerConnection
    n: int
    stale_limit: float = DEFAULT_STALE_LIMIT
    every: float | None = None  # device samples between state messages (None: not subscribed)
    next_k: float = 0.0  # the sample number at which the next state is due
    pending: bool = False  # woken for a state, not sent yet
    force_send: bool = False  # send the newest state even if no new row (the device is silent)
    stats: str | None = None
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    tokens: float = 0.0
    refilled: float = 0.0
    limited: float = 0.0  # when the last rate-limit error went out


class AppServer:
    """The endpoint on ``link`` (``driver.app.endpoint.Link``, not imported: it imports this module):
    ``await serve(on_bound, until)`` in the endpoint's process."""

    def __init__(self, link: Any, host: str, port: int, token: str | None = None, *,
                 max_clients: int = 16, message_rate: float = 2000.0) -> None:
        self.link, self.host, self.port, self.token = link, host, port, token
        self.max_clients, self.message_rate = max_clients, message_rate
        self.gate = Gate(host, token)
        self.gate.full = lambda: len(self.clients) >= self.max_clients
        self.view = StateView(link.ring)  # type: ignore[arg-type]
        self.dt = float(link.device["dt"])
        self.limit = float(link.device["force_limit"])
        self.clients: set[_Client] = set()
        self.controller: _Client | None = None
        self._count = itertools.count(1)

    async def serve(self, on_bound, until: asyncio.Event) -> None:
        """Listen; ``on_bound(port)`` once bound; serve until ``until`` is set."""
        async with serve(self._handler, self.host, self.port, process_request=self.gate.process_request,
                         compression=None, max_size=MAX_MESSAGE, max_queue=16, logger=log) as server:
            self.port = self.gate.port = server.sockets[0].getsockname()[1]
            on_bound(self.port)
            watch = asyncio.create_task(self._watch())
            await until.wait()
            watch.cancel()

    def on_wake(self) -> None:
        """The loop says a state is due."""
        self._tick()

    def _tick(self) -> None:
        newest = self.view.newest_k()
        self.link.set_due(None)
        for c in self.clients:
            if c.every is not None and not c.pending and newest >= c.next_k:
                c.pending = True
                c.wake.set()
        self._update_due()

    def _update_due(self) -> None:
        due = [c.next_k for c in self.clients if c.every is not None and not c.pending]
        self.link.set_due(math.ceil(min(due)) if due else None)

    async def _watch(self) -> None:
        """The daemon's stats (every second) to subscribers; a state every 0.1 s while no new row
        comes (the device is silent: the status says why)."""
        last_row, last_stats = -2, self.link.stats_count
        while True:
            await asyncio.sleep(0.1)
            row = self.view.newest_row()
            subs = [c for c in self.clients if c.every is not None]
            if row == last_row:
                for c in subs:
                    c.force_send = True
                    c.wake.set()
            last_row = row
            if self.link.stats_count != last_stats:
                last_stats = self.link.stats_count
                for c in subs:
                    c.stats = self.link.stats_text
                    c.wake.set()

    async def _sender(self, c: _Client) -> None:
        """This client's states (and stats), newest only: at most one message in flight."""
        try:
            await self._send_loop(c)
        except ConnectionClosed:
            pass  # the handler cleans up

    async def _send_loop(self, c: _Client) -> None:
        while True:
            await c.wake.wait()
            c.wake.clear()
            if c.stats is not None:
                text, c.stats = c.stats, None
                await c.ws.send(text)
            if c.every is None:
                c.pending = False
                continue
            got = self.view.numbers()
            forced, c.force_send = c.force_send, False
            if got is None or (got[1] < c.next_k and not forced):
                c.pending = False
                self._update_due()
                continue
            nums, newest, flags = got
            # the next one due an interval on; behind by more than one (rows come sparse, or the client
            # is slow), catch up by one at most: no burst of stale states
            c.next_k += c.every
            if c.next_k <= newest - c.every:
                c.next_k = float(newest)
            c.pending = False
            self._update_due()
            await c.ws.send(state_message(nums, self._status(c, flags)))

    def _status(self, c: _Client, flags: int) -> dict:
        applied = self.link.applied()
        return {"mode": self.link.mode(), "control": applied[0] if applied is not None else "config",
                "scene": self._scene(), "in_control": self.controller is c,
                "controlled": self.controller is not None, **flag_status(flags)}

    def _scene(self) -> dict:
        applied = self.link.applied()
        return applied[1] if applied is not None else self.link.device["config_scene"]

    async def _handler(self, ws: ServerConnection) -> None:
        c = _Client(ws, next(self._count), tokens=self.message_rate / 10, refilled=time.monotonic())
        self.clients.add(c)
        sender = asyncio.create_task(self._sender(c))
        try:
            await ws.send(json.dumps(finite(self._hello(c))))
            async for raw in ws:
                reply = await self._receive(c, raw)
                if reply is not None:
                    await ws.send(json.dumps(reply))
        except ConnectionClosed:
            pass
        finally:
            sender.cancel()
            self.clients.discard(c)
            if self.controller is c:
                self._release()  # a vanished app leaves the brakes released
            self._update_due()

    def _hello(self, c: _Client) -> dict:
        dev = {k: v for k, v in self.link.device.items() if k != "config_scene"}
        return {"type": "hello", "version": m.VERSION, "client": c.n,
                "device": {"firmware": self.link.firmware(), **dev, "scene": self._scene()},
                "state_keys": self.view.keys, "controlled": self.controller is not None}

    # ------------------------------------------------------------------ messages
    async def _receive(self, c: _Client, raw: str | bytes) -> dict | None:
        """Act on one message; the reply to send, if any."""
        now = time.monotonic()
        c.tokens = min(self.message_rate / 10, c.tokens + (now - c.refilled) * self.message_rate)
        c.refilled = now
        if c.tokens < 1.0:  # a flooding client must not take the loop's GIL: drop, say so now and then
            if now - c.limited > 0.1:
                c.limited = now
                return {"type": "error", "message": f"more than {self.message_rate:g} messages/s: dropped"}
            return None
        c.tokens -= 1.0
        cmd = m.parse(raw)
        if isinstance(cmd, m.Rejected):
            return _error(cmd.message, cmd.id)
        try:
            return await self._act(c, cmd)
        except Exception as err:  # a bug here must not end the connection, nor the endpoint
            log.exception("app message %s failed", cmd.type)
            return _error(f"{cmd.type}: internal error: {type(err).__name__}: {err}", cmd.id)

    async def _act(self, c: _Client, cmd: m.Command) -> dict | None:
        kind, mid = cmd.type, cmd.id
        if kind in m.COMMANDS and self.controller is not None and self.controller is not c:
            return _error(f"{kind}: another client (#{self.controller.n}) holds control; this one may read "
                          "until it releases or disconnects", mid)
        note = None
        if kind == "subscribe":
            c.every = 1.0 / (cmd.value * self.dt)
            c.next_k = self.view.newest_k() + 1.0
            self._update_due()
        elif kind == "unsubscribe":
            c.every = None
            self._update_due()
        elif kind == "set_stale_limit":
            c.stale_limit = cmd.value
        elif kind == "ping":
            return {"type": "pong", "t": time.monotonic(), **({"id": mid} if mid is not None else {})}
        elif kind == "set_force":
            f, clamped = m.clamp_force(cmd.value, self.limit)
            self.link.post(FORCE, f, c.stale_limit, stamp_ns=time.perf_counter_ns())
            self.controller = c
            if clamped:
                note = (f"set_force: |F| = {math.hypot(*cmd.value):.3g} N is beyond the device's range "
                        f"({self.limit:.3g} N): clamped to [{f[0]:.4g}, {f[1]:.4g}, {f[2]:.4g}] N")
        elif kind == "set_scene":
            scene = cmd.value
            if "scenario_file" in scene:
                return _error("set_scene: scenario_file is not accepted from apps (paper scenario ids only)",
                              mid)
            try:
                sid, spec = await self.link.build_scene(scene)  # checked and built in the daemon
            except (TimeoutError, ValueError) as err:
                return _error(f"set_scene: {err}", mid)
            if self.controller is not None and self.controller is not c:  # taken while we waited
                return _error("set_scene: another client took control meanwhile", mid)
            self.link.post(SCENE, scene_id=sid, scene=spec)
            self.controller = c
        elif kind == "release":
            self._release()
        if note is not None:
            return _error(note, mid, applied=True)
        return {"type": "ack", "id": mid, "of": kind} if mid is not None else None

    def _release(self) -> None:
        self.link.post(RELEASE)
        self.controller = None


def _error(message: str, mid=None, **extra) -> dict:
    out = {"type": "error", "message": message, **extra}
    if mid is not None:
        out["id"] = mid
    return out


__all__ = ["AppServer", "MAX_MESSAGE"]
