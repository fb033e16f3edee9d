"""The app endpoint: a WebSocket (``ws://127.0.0.1:P/ws``) and the dashboard (``http://127.0.0.1:P/``)
served by the daemon's process, in ITS OWN thread running an asyncio loop (``websockets``).

The 1 kHz loop never waits for it: commands reach the loop through the single-slot mailbox
(driver/app/mailbox.py), read once per cycle; state leaves through the telemetry ring the loop
writes anyway (driver/app/state.py). After a row the loop wakes this thread only when a
subscriber's next state is due (``Daemon.app_due_k``, in device samples), so the sends run in the
cycle's slack, right after the command went out, not across the next frame's arrival. Each subscriber has at
most one state message in flight: one that cannot keep up gets the newest state when it can take
one, never a queue (memory stays bounded whatever a client does).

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
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from driver.config import ConfigError, parse_scene

from . import messages as m
from .http import WS_PATH, Gate, is_loopback
from .mailbox import DEFAULT_STALE_LIMIT, FORCE, RELEASE, SCENE
from .state import StateView, finite, flag_status, state_message, stats_message

if TYPE_CHECKING:
    from driver.daemon import Daemon

log = logging.getLogger("driver.app")
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 29537
_NEVER = 1 << 62
MAX_MESSAGE = 64 * 1024  # bytes; a longer message closes the connection (1009)


class AppConfigError(ValueError):
    """The endpoint cannot be started as asked (host without token, port in use...)."""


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


def force_limit(daemon: Daemon) -> float:
    """The largest force the brakes can display at the home pose [N]: max ‖Jᵀτ‖, |τ_i| ≤ τ_max."""
    from estimator.params import HOME

    step = daemon.config_step
    J = step.kin.jacobian_flat(HOME)
    tm = step.params.brake_max_torque
    best = 0.0
    for s in itertools.product((-tm, tm), repeat=3):
        f = [sum(J[3 * r + c] * s[r] for r in range(3)) for c in range(3)]  # Jᵀτ, J row-major
        best = max(best, math.sqrt(sum(v * v for v in f)))
    return best


class AppServer:
    """``AppServer(daemon, host, port, token).start()`` … ``stop()``; ``port`` 0 picks a free one."""

    def __init__(self, daemon: Daemon, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 token: str | None = None, *, max_clients: int = 16, message_rate: float = 2000.0,
                 stats_every: float = 1.0, rt_priority: int = 0, cpus: set[int] | None = None) -> None:
        if daemon.mailbox is None or daemon.app_step is None:
            raise AppConfigError("the daemon was made without a mailbox: Daemon(..., mailbox=Mailbox())")
        if token is not None and not token:
            raise AppConfigError("--app-token: expected a non-empty token")
        if not is_loopback(host) and token is None:
            raise AppConfigError(f"--app-host {host}: not a loopback address; anyone who can reach it could "
                                 "drive the device, so give --app-token T (every client must present it)")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise AppConfigError(f"--app-port: expected 0..65535, got {port!r}")
        self.daemon, self.host, self.token = daemon, host, token
        self.port = port
        self.max_clients, self.message_rate, self.stats_every = max_clients, message_rate, stats_every
        #: the endpoint thread's own SCHED_FIFO priority (0: normal) and CPUs (None: any): a thread that
        #: holds the GIL and is preempted by another process makes the loop wait for the GIL
        self.rt_priority, self.cpus = rt_priority, cpus
        self.rt_warnings: list[str] = []
        self.gate = Gate(host, token)
        self.view = StateView(daemon.ring)
        self.limit = force_limit(daemon)
        self.clients: set[_Client] = set()
        self.controller: _Client | None = None
        self._count = itertools.count(1)
        self._aloop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.thread_id: int | None = None  # the endpoint thread's native id (benches read its CPU time)
        cfg = daemon.cfg
        self._device = {"node_base": cfg.node_base, "encoder_bits": cfg.encoder_bits, "dt": cfg.dt,
                        "estimator": {"kind": cfg.observer, "gain": cfg.gain()},
                        "velocity_filter": cfg.velocity_filter, "force_limit": self.limit,
                        "brake_max_current": daemon.config_step.params.brake_max_current,
                        "stale_limit_default": DEFAULT_STALE_LIMIT,
                        "workspace": {"home": [0.0, 0.0, 0.110], "display_min": [-0.06, -0.06, 0.075],
                                      "display_max": [0.06, 0.06, 0.17]}}

    # ------------------------------------------------------------------ life cycle (caller's thread)
    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}{WS_PATH}"

    def start(self, timeout: float = 10.0) -> AppServer:
        self._thread = threading.Thread(target=self._run, name="app-endpoint", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise AppConfigError(f"the app endpoint did not start within {timeout:g} s")
        if self._error is not None:
            raise AppConfigError(f"app endpoint on {self.host}:{self.port}: {self._error}") from self._error
        self.daemon.app_notify = self._notify
        return self

    def stop(self) -> None:
        """Close every connection and end the thread (idempotent)."""
        self.daemon.app_due_k = _NEVER
        if self._aloop is not None and self._stop is not None and self._thread is not None:
            try:
                self._aloop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass  # already closed
            self._thread.join(10.0)

    def __enter__(self) -> AppServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ the loop's side (its thread)
    def _notify(self) -> None:
        """Called by the loop after a row when a state is due: hand over to this endpoint's thread."""
        try:
            self._aloop.call_soon_threadsafe(self._tick)  # type: ignore[union-attr]
        except RuntimeError:
            pass  # the endpoint is stopping

    # ------------------------------------------------------------------ the endpoint's thread
    def _run(self) -> None:
        self.thread_id = threading.get_native_id()
        self._place()
        try:
            asyncio.run(self._main())
        except BaseException as err:  # reported by start(), or logged if it fails later
            self._error = err
            self._ready.set()
            log.error("app endpoint failed: %r", err)

    def _place(self) -> None:
        """This thread's CPUs and priority, as asked (a refusal is a warning, never fatal)."""
        import os

        from driver.bus.rt import set_fifo

        try:
            if self.cpus:
                os.sched_setaffinity(0, self.cpus)
            if self.rt_priority:
                set_fifo(self.rt_priority)
        except (OSError, ValueError, AttributeError) as err:
            self.rt_warnings.append(f"app endpoint thread: placement refused ({err})")

    async def _main(self) -> None:
        self._aloop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self.gate.full = lambda: len(self.clients) >= self.max_clients
        async with serve(self._handler, self.host, self.port, process_request=self.gate.process_request,
                         compression=None, max_size=MAX_MESSAGE, max_queue=16, logger=log) as server:
            self.port = self.gate.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            watch = asyncio.create_task(self._watch())
            await self._stop.wait()
            watch.cancel()
            if self.controller is not None:
                self._release()

    def _tick(self) -> None:
        newest = self.view.newest_k()
        self.daemon.app_due_k = _NEVER
        for c in self.clients:
            if c.every is not None and not c.pending and newest >= c.next_k:
                c.pending = True
                c.wake.set()
        self._update_due()

    def _update_due(self) -> None:
        due = [c.next_k for c in self.clients if c.every is not None and not c.pending]
        self.daemon.app_due_k = math.ceil(min(due)) if due else _NEVER

    async def _watch(self) -> None:
        """Stats every ``stats_every`` s; a state every 0.1 s while no new row comes (device silent)."""
        d = self.daemon
        snap, t_snap = d.timing.snapshot(), time.monotonic()
        last_row = -2
        while True:
            await asyncio.sleep(0.1)
            row = self.view.newest_row()
            subs = [c for c in self.clients if c.every is not None]
            if row == last_row:
                for c in subs:
                    c.force_send = True
                    c.wake.set()
            last_row = row
            now = time.monotonic()
            if now - t_snap >= self.stats_every:
                new = d.timing.snapshot()
                window = new.minus(snap).summary()
                snap, t_since, t_snap = new, now - t_snap, now
                totals = {"cycles": d.cycles, "stale_events": d.stale_events, "step_errors": d.step_errors,
                          "telemetry_dropped": d.writer.dropped}
                text = json.dumps(stats_message(window, t_since, d.mode.value, totals))
                for c in subs:
                    c.stats = text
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
            c.next_k = c.next_k + c.every if c.next_k + c.every > newest else newest + c.every
            c.pending = False
            self._update_due()
            await c.ws.send(state_message(nums, self._status(c, flags)))

    def _status(self, c: _Client, flags: int) -> dict:
        d = self.daemon
        intent = d.app_intent
        return {"mode": d.mode.value, "control": intent.kind if intent is not None else "config",
                "scene": self._scene(), "in_control": self.controller is c,
                "controlled": self.controller is not None, **flag_status(flags)}

    def _scene(self) -> dict:
        intent = self.daemon.app_intent
        return intent.scene if intent is not None else self.daemon.cfg.scene

    async def _handler(self, ws: ServerConnection) -> None:
        c = _Client(ws, next(self._count), tokens=self.message_rate / 10, refilled=time.monotonic())
        self.clients.add(c)
        sender = asyncio.create_task(self._sender(c))
        try:
            await ws.send(json.dumps(finite(self._hello(c))))
            async for raw in ws:
                reply = self._receive(c, raw)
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
        nodes = self.daemon.client.nodes
        fw = {name: list(n.fw) if n.fw is not None else None for name, n in nodes.items()}
        return {"type": "hello", "version": m.VERSION, "client": c.n,
                "device": {"firmware": fw, **self._device, "scene": self._scene()},
                "state_keys": self.view.keys, "controlled": self.controller is not None}

    # ------------------------------------------------------------------ messages
    def _receive(self, c: _Client, raw: str | bytes) -> dict | None:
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
            return self._act(c, cmd)
        except Exception as err:  # a bug here must not end the connection, nor the endpoint
            log.exception("app message %s failed", cmd.type)
            return _error(f"{cmd.type}: internal error: {type(err).__name__}: {err}", cmd.id)

    def _act(self, c: _Client, cmd: m.Command) -> dict | None:
        kind, mid = cmd.type, cmd.id
        if kind in m.COMMANDS and self.controller is not None and self.controller is not c:
            return _error(f"{kind}: another client (#{self.controller.n}) holds control; this one may read "
                          "until it releases or disconnects", mid)
        note = None
        if kind == "subscribe":
            c.every = 1.0 / (cmd.value * self.daemon.cfg.dt)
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
            self.daemon.mailbox.post(FORCE, self.daemon.app_step, force=f,  # type: ignore[union-attr]
                                     stale_limit=c.stale_limit)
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
                spec = parse_scene(scene)
                step = self.daemon.app_step if spec["type"] == "none" else self.daemon.scene_step(spec)
            except (ConfigError, ValueError) as err:
                return _error("set_scene: " + str(err).replace("config key ", "key "), mid)
            self.daemon.mailbox.post(SCENE, step, scene=spec)  # type: ignore[union-attr]
            self.controller = c
        elif kind == "release":
            self._release()
        if note is not None:
            return _error(note, mid, applied=True)
        return {"type": "ack", "id": mid, "of": kind} if mid is not None else None

    def _release(self) -> None:
        self.daemon.mailbox.post(RELEASE, self.daemon.app_step)  # type: ignore[union-attr]
        self.controller = None


def _error(message: str, mid=None, **extra) -> dict:
    out = {"type": "error", "message": message, **extra}
    if mid is not None:
        out["id"] = mid
    return out


__all__ = ["AppConfigError", "AppServer", "DEFAULT_HOST", "DEFAULT_PORT", "force_limit"]
