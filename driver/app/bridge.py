"""The daemon's side of the app endpoint: :class:`AppBridge` starts the endpoint's process and
serves it from a light thread of the daemon's process.

The endpoint process (driver/app/endpoint.py) talks to the loop only through shared memory
(driver/app/shared.py). What it cannot do there goes through a control socket to this thread:
building a scene's ControlStep (rare; a few hundred µs of this process's GIL, in a thread that is
not the loop), and, every 0.1 s and every second, the loop's mode, the nodes' firmware and the
loop's timing statistics. If the endpoint process dies, this thread releases the brakes in its
place (a scene would otherwise outlive its app) and says so.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import select
import socket
import subprocess
import sys
import threading
import time
from typing import TYPE_CHECKING

from driver.bus import rt
from driver.config import ConfigError, parse_scene

from .http import is_loopback
from .mailbox import DEFAULT_STALE_LIMIT, RELEASE
from .shared import SEQ, SlotWriter
from .state import stats_message

if TYPE_CHECKING:
    from driver.daemon import Daemon

log = logging.getLogger("driver.app")
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 29537
KEEP_STEPS = 4  # scene steps kept: the one the loop runs and the few just built


class AppConfigError(ValueError):
    """The endpoint cannot be started as asked (host without token, port in use...)."""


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


def device_info(daemon: Daemon) -> dict:
    cfg = daemon.cfg
    return {"node_base": cfg.node_base, "encoder_bits": cfg.encoder_bits, "dt": cfg.dt,
            "estimator": {"kind": cfg.observer, "gain": cfg.gain()}, "velocity_filter": cfg.velocity_filter,
            "force_limit": force_limit(daemon),
            "brake_max_current": daemon.config_step.params.brake_max_current,
            "stale_limit_default": DEFAULT_STALE_LIMIT, "config_scene": cfg.scene,
            "workspace": {"home": [0.0, 0.0, 0.110], "display_min": [-0.06, -0.06, 0.075],
                          "display_max": [0.06, 0.06, 0.17]}}


class AppBridge:
    """``AppBridge(daemon, host, port, token).start()`` … ``stop()``; ``port`` 0 picks a free one."""

    def __init__(self, daemon: Daemon, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 token: str | None = None, *, cpus: set[int] | None = None, rt_priority: int = 0,
                 server: dict | None = None, start_timeout: float = 30.0) -> None:
        if daemon.app is None:
            raise AppConfigError("the daemon was made without an app port: Daemon(..., app=AppPort(...))")
        if token is not None and not token:
            raise AppConfigError("--app-token: expected a non-empty token")
        if not is_loopback(host) and token is None:
            raise AppConfigError(f"--app-host {host}: not a loopback address; anyone who can reach it could "
                                 "drive the device, so give --app-token T (every client must present it)")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise AppConfigError(f"--app-port: expected 0..65535, got {port!r}")
        self.daemon, self.host, self.port, self.token = daemon, host, port, token
        #: where the endpoint process runs: its CPUs (None: any) and SCHED_FIFO priority (0: normal)
        self.cpus, self.rt_priority = cpus, rt_priority
        self.server_kw, self.start_timeout = dict(server or {}), start_timeout
        self.proc: subprocess.Popen | None = None
        self.lost = False  # the endpoint process died while the daemon ran
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._built: list[int] = []

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}/ws"

    # ------------------------------------------------------------------ life cycle
    def start(self) -> AppBridge:
        port_obj = self.daemon.app
        mine, theirs = socket.socketpair()
        ring = port_obj.ring  # type: ignore[union-attr]
        cfg = {"shm": port_obj.block.shm.name, "capacity": ring.capacity, "width": ring.width,  # type: ignore[union-attr]
               "fields": [list(f) for f in ring.fields], "host": self.host, "port": self.port,
               "token": self.token, "device": device_info(self.daemon), "ctrl_fd": theirs.fileno(),
               "wake_fd": port_obj.read_fd, "server": self.server_kw}  # type: ignore[union-attr]
        setup = rt.child_placement(self.cpus, self.rt_priority)  # never on the loop's CPU when told so

        fds = (theirs.fileno(), port_obj.read_fd)  # type: ignore[union-attr]
        self.proc = subprocess.Popen([sys.executable, "-m", "driver.app.endpoint"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, pass_fds=fds,
                                     preexec_fn=setup if self.cpus or self.rt_priority else None)
        theirs.close()
        self._sock = mine
        self.proc.stdin.write(json.dumps(cfg) + "\n")  # type: ignore[union-attr]
        self.proc.stdin.close()  # type: ignore[union-attr]
        line = self._first_line()
        if not line.startswith("listening "):
            self.stop()
            why = line[6:] if line.startswith("error ") else (line or "no answer")
            raise AppConfigError(f"app endpoint on {self.host}:{self.port}: {why.strip()}")
        self.port = int(line.split()[1])
        self._thread = threading.Thread(target=self._serve, name="app-bridge", daemon=True)
        self._thread.start()
        return self

    def _first_line(self) -> str:
        r, _, _ = select.select([self.proc.stdout], [], [], self.start_timeout)  # type: ignore[list-item,union-attr]
        return self.proc.stdout.readline() if r else ""  # type: ignore[union-attr]

    def stop(self) -> None:
        """End the endpoint process (closing its control socket ends it) and this thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self.proc is not None:
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self) -> AppBridge:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ the bridge thread
    def _send(self, msg: dict) -> None:
        self._sock.sendall((json.dumps(msg) + "\n").encode())  # type: ignore[union-attr]

    def _serve(self) -> None:
        d, buf = self.daemon, b""
        snap, t_snap, t_status = d.timing.snapshot(), time.monotonic(), 0.0
        try:
            while not self._stop.is_set():
                r, _, _ = select.select([self._sock], [], [], 0.1)
                if r:
                    data = self._sock.recv(65536)  # type: ignore[union-attr]
                    if not data:
                        self._endpoint_lost()
                        return
                    buf += data
                    while b"\n" in buf:
                        line, buf = buf.split(b"\n", 1)
                        self._request(json.loads(line))
                now = time.monotonic()
                if now - t_status >= 0.1:
                    t_status = now
                    fw = {n: list(i.fw) if i.fw is not None else None for n, i in d.client.nodes.items()}
                    self._send({"op": "status", "mode": d.mode.value, "firmware": fw})
                if now - t_snap >= 1.0:
                    new = d.timing.snapshot()
                    totals = {"cycles": d.cycles, "stale_events": d.stale_events,
                              "step_errors": d.step_errors, "telemetry_dropped": d.writer.dropped}
                    text = json.dumps(stats_message(new.minus(snap).summary(), now - t_snap, d.mode.value,
                                                    totals))
                    snap, t_snap = new, now
                    self._send({"op": "stats", "text": text})
        except OSError:
            if not self._stop.is_set():
                self._endpoint_lost()

    def _request(self, msg: dict) -> None:
        if msg.get("op") != "scene":
            return
        sid = int(msg["id"])
        try:
            spec = parse_scene(msg["scene"])
            step = self.daemon.app_step if spec["type"] == "none" else self.daemon.scene_step(spec)
        except (ConfigError, ValueError) as err:
            self._send({"op": "scene_error", "id": sid, "message": str(err).replace("config key ", "key ")})
            return
        port = self.daemon.app
        steps = port.steps  # type: ignore[union-attr]
        port.scenes[sid] = spec  # type: ignore[union-attr]
        steps[sid] = step
        self._built.append(sid)
        running = self.daemon.step
        while len(self._built) > KEEP_STEPS:  # bounded; never the one the loop runs
            old = self._built.pop(0)
            if steps.get(old) is running:
                self._built.append(old)
                break
            steps.pop(old, None)
            port.scenes.pop(old, None)  # type: ignore[union-attr]
        self._send({"op": "scene_ok", "id": sid, "scene": spec})

    def _endpoint_lost(self) -> None:
        """The endpoint process is gone: brakes released in its place (it was the slot's one writer)."""
        self.lost = True
        port = self.daemon.app
        w = SlotWriter(port.block)  # type: ignore[union-attr]
        w.seq = port.ints[SEQ]  # type: ignore[union-attr]
        w.post(RELEASE)
        log.error("the app endpoint process ended (exit %s): apps are disconnected, brakes released",
                  self.proc.poll() if self.proc is not None else None)


__all__ = ["AppBridge", "AppConfigError", "DEFAULT_HOST", "DEFAULT_PORT", "device_info", "force_limit"]
