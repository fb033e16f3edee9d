"""The Python client of the app endpoint (blocking flavour; ``driver.app.aio`` is the asyncio one).

::

    from driver.app import connect

    with connect("127.0.0.1", 29537) as dev:           # token=... if the daemon asks for one
        print(dev.hello["device"]["estimator"])
        dev.set_scene({"type": "wall", "point": [0, 0, 0.105], "normal": [0, 0, 1]})
        for s in dev.states(100):                      # state messages at 100 Hz
            print(s.t, s.F_hat, s.F_rendered)
        dev.set_force((0.0, 0.0, 1.0))                 # N; re-send faster than the stale limit
        dev.release()

A reader thread takes every message off the socket: the newest state is kept (:meth:`state`),
:meth:`states` yields each new one, errors are kept in :attr:`errors` (the last 100) and raised
by the commands that wait for their answer (set_scene, release, set_stale_limit). ``set_force``
does not wait: an app streams it at its own rate.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from urllib.parse import quote

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect as ws_connect

DEFAULT_PORT = 29537  # driver.app.server.DEFAULT_PORT (not imported: the client needs no server code)
Vec = tuple[float | None, float | None, float | None]


class AppError(RuntimeError):
    """The endpoint answered a command with an error; the message is the server's."""


@dataclass(frozen=True)
class State:
    """One state message (SI: s, m, m/s, rad, N, A); ``raw`` has every key the server sent."""

    t: float
    x: Vec
    xdot: Vec
    theta: Vec
    F_hat: Vec  # the sensorless estimate of the user's force
    F_d: Vec  # the desired force
    F_rendered: Vec  # the force the commanded brake torques display
    currents: Vec
    status: dict
    raw: dict

    @classmethod
    def from_message(cls, msg: dict) -> State:
        v = {k: tuple(msg[k]) for k in ("x", "xdot", "theta", "F_hat", "F_d", "F_rendered", "currents")}
        return cls(t=msg["t"], status=msg.get("status", {}), raw=msg, **v)

    def __getitem__(self, key: str):
        return self.raw[key]


def ws_url(host: str, port: int, token: str | None) -> str:
    h = f"[{host}]" if ":" in host and not host.startswith("[") else host
    return f"ws://{h}:{port}/ws" + (f"?token={quote(token, safe='')}" if token else "")


class _Inbox:
    """What both clients do with a server message: the newest state, stats and errors kept."""

    _state: State | None
    _seq: int
    stats: dict | None
    errors: deque

    def _take(self, msg: dict) -> None:
        kind = msg.get("type")
        if kind == "state":
            self._state = State.from_message(msg)
            self._seq += 1
        elif kind == "stats":
            self.stats = msg
        elif kind == "error":
            self.errors.append(msg)


class Device(_Inbox):
    """A connected app (see the module docstring); made by :func:`connect`."""

    def __init__(self, ws, timeout: float = 5.0) -> None:
        self.ws = ws
        self.timeout = timeout
        self.hello: dict = json.loads(ws.recv(timeout))
        if self.hello.get("type") != "hello":
            raise AppError(f"expected a hello message first, got {self.hello!r}")
        self.errors: deque[dict] = deque(maxlen=100)
        self.stats: dict | None = None
        self._state: State | None = None
        self._seq = 0  # states received
        self._rate: float | None = None
        self._ids = itertools.count(1)
        self._answers: dict[str, dict] = {}
        self._cv = threading.Condition()
        self._closed: BaseException | None = None
        self._reader = threading.Thread(target=self._read, name="app-client", daemon=True)
        self._reader.start()

    # ------------------------------------------------------------------ reading (its own thread)
    def _read(self) -> None:
        try:
            for raw in self.ws:
                msg = json.loads(raw)
                with self._cv:
                    self._take(msg)
                    if isinstance(msg.get("id"), str) and msg["id"].startswith("py"):
                        self._answers[msg["id"]] = msg
                    self._cv.notify_all()
        except ConnectionClosed as err:
            self._closed = err
        except Exception as err:  # a reader that dies must wake the waiters, not leave them hanging
            self._closed = err
        finally:
            with self._cv:
                self._closed = self._closed or ConnectionError("connection closed")
                self._cv.notify_all()

    def _wait(self, pred, timeout: float | None, what: str):
        end = time.monotonic() + (self.timeout if timeout is None else timeout)
        with self._cv:
            while (got := pred()) is None:
                if self._closed is not None:
                    raise ConnectionError(f"the endpoint closed the connection ({self._closed})")
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {what} within {self.timeout if timeout is None else timeout:g} s")
                self._cv.wait(left)
            return got

    # ------------------------------------------------------------------ commands
    def send(self, msg: dict) -> None:
        """Send any message of the contract as it is (NaN/inf raise ValueError here: not JSON)."""
        self.ws.send(json.dumps(msg, allow_nan=False))

    def _call(self, msg: dict, timeout: float | None = None) -> dict:
        mid = f"py{next(self._ids)}"
        self.send({**msg, "id": mid})
        ans = self._wait(lambda: self._answers.pop(mid, None), timeout, f"answer to {msg['type']}")
        if ans.get("type") == "error" and not ans.get("applied"):
            raise AppError(ans["message"])
        return ans

    def subscribe(self, rate: float) -> None:
        """State messages at ``rate`` Hz (1..1000) from now on."""
        self._call({"type": "subscribe", "rate": rate})
        self._rate = rate

    def state(self, timeout: float | None = None) -> State:
        """The newest state (subscribes at 100 Hz first if not subscribed)."""
        if self._rate is None:
            self.subscribe(100.0)
        return self._wait(lambda: self._state, timeout, "state message")

    def states(self, rate: float = 100.0, timeout: float | None = None) -> Iterator[State]:
        """Each new state at ``rate`` Hz, forever (break out of the loop to stop); a slow consumer
        gets the newest state, not a backlog."""
        if self._rate != rate:
            self.subscribe(rate)
        seen = self._seq
        while True:
            seen = self._wait(lambda s=seen: self._seq if self._seq > s else None, timeout, "state message")
            yield self._state  # type: ignore[misc]

    def set_force(self, force: Sequence[float]) -> None:
        """Desired force [N] (3 numbers); the loop renders zero after the stale limit without a new one."""
        f = [float(v) for v in force]
        if len(f) != 3:
            raise ValueError(f"set_force: expected 3 numbers [N], got {len(f)}")
        self.send({"type": "set_force", "force": f})

    def set_scene(self, scene: dict | None = None, /, **kw) -> None:
        """A scene of the daemon's vocabulary: ``set_scene({"type": "wall", ...})`` or
        ``set_scene(type="viscous", b=5.0)``; raises AppError naming a bad key."""
        self._call({"type": "set_scene", "scene": {**(scene or {}), **kw}})

    def set_stale_limit(self, seconds: float) -> None:
        self._call({"type": "set_stale_limit", "stale_limit": seconds})

    def release(self) -> None:
        """No scene, brakes at zero; gives up control."""
        self._call({"type": "release"})

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        self.ws.close()
        self._reader.join(5.0)

    def __enter__(self) -> Device:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def connect(host: str = "127.0.0.1", port: int = DEFAULT_PORT, token: str | None = None, *,
            timeout: float = 5.0) -> Device:
    """Connect to a daemon's app endpoint; the device object has the hello in ``.hello``.
    No proxy is ever used (the endpoint is local)."""
    # entering the connector yields the connection in every websockets ≥ 14 (17 deprecates using
    # connect()'s return value directly); Device.close() closes it
    ws = ws_connect(ws_url(host, port, token), open_timeout=timeout, proxy=None, compression=None,
                    max_size=1 << 20).__enter__()
    return Device(ws, timeout)


__all__ = ["AppError", "DEFAULT_PORT", "Device", "State", "connect", "ws_url"]
