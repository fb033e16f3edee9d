"""The real-time control daemon: one ControlStep per encoder frame; the device is the clock master.

``Daemon(bus, config).run(n_cycles=None, duration=None)`` is the whole loop, usable in-process (the
HIL kit, tests) and by ``haptics daemon``. Per cycle::

    ENCODER frame k arrives ──▶ decode (client) ──▶ ControlStep (Kalman velocity → FK → observer
    → scene + force approximation → brake map) ──▶ BRAKE_CMD sent ──▶ timing + one telemetry row

Device time is t = k·dt with k the client's sample number, counted from the first sample this
daemon received (the wire has an 8-bit counter, no absolute time) and advanced by the counter, so
lost frames keep the time right. Start-up: the encoder node's heartbeat (firmware checked), then the
loop runs from the first ENCODER frame on; the brake node must have been heard within
``heartbeat_timeout`` too, else :class:`~driver.client.NodeMissingError` names it (a lockstep
emulator's brake node only speaks once the device runs, hence after, not before, the first frame).

**One controller per device.** Before its first command the daemon watches the bus for
``loop.listen`` s (or until the device has streamed ``LISTEN_SAMPLES`` samples with no command
from anyone): valid BRAKE_CMD frames for its node base that it did not send (the transports
deliver other senders' frames, never its own) or BRAKE_STATUS frames with FAULT_CONFLICT (the
node's report of two command streams; ``DeviceClient.conflict`` says how many count), and it
refuses to start, having sent nothing (not even zero
currents: the other host is in control). Seen later, while it runs, either stops it with the
brakes at zero. Both raise :class:`~driver.client.CommandConflictError` naming the other sender.

**Timer fallback / safety.** The loop waits at most ``frame_timeout`` after the last frame, then
ticks once per period on its own. No fresh encoder sample for longer than ``stale_limit`` → the
brakes are commanded to zero (every tick, so the nodes do not trip their watchdog), the status
says why; when frames return the loop resynchronises (any counter accepted, the ControlStep state
re-initialised at that sample) and controls again. A ControlStep that raises sends zero current
for that sample and re-initialises at the next. :meth:`Daemon.stop` (signal handlers call it)
ends the loop within one frame timeout; shutdown ALWAYS sends zero-current commands, then flushes
telemetry and recorders.

**Hygiene** (driver/bus/rt.py): helper threads (telemetry writer, CAN recorder) start first, then GC
frozen + disabled (gen-0 collections only in the cycle's slack), timer slack 1 ns, optional
SCHED_FIFO / CPU pinning of the loop thread with a warning fallback. Per cycle the loop writes
telemetry with one ``pack_into`` and sends a reused ``can.Message``; the ControlStep's own
tuples are the remaining allocations.

Status: one line every ``status_every`` s (from the writer thread, never the loop) and the full
timing table at exit (:func:`driver.timing.format_table`).

**Apps** (``app=``, driver/app/): the app endpoint runs in its own process and publishes its whole
control intent in a single-slot mailbox in shared memory (:class:`~driver.app.shared.AppPort`);
``_update`` reads the slot once per cycle and never waits. An intent names the ControlStep to run
(the app's force step, or a scene's) and, for ``set_force``, the desired force and its deadline:
past it the loop renders zero desired force (flag FLAG_APP_STALE). Steps with the same estimator,
velocity filter and brake map (every controlled step here) share the state's shape, so a switch
between them keeps the state; a switch from free motion re-initialises it at that sample
(FLAG_RESYNC). The telemetry ring lives in the same shared memory, so state leaves by it; after
each row the loop publishes the row count and, when the endpoint asked for it (a due device
sample), wakes it, so its sends run in the cycle's slack.
"""

from __future__ import annotations

import enum
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import Protocol

import can
import numpy as np

from driver.app.mailbox import FORCE, SCENE, Intent
from driver.app.shared import APPLIED, DUE, HEAD, AppPort
from driver.bus import rt
from driver.client import CommandConflictError, DeviceClient, NodeMissingError
from driver.config import DaemonConfig, load_config, make_observer, make_scene, make_velocity, parse_config
from driver.protocol import ENC_STATUS_GLITCH, ENC_STATUS_REBOOT, NodeIds
from driver.telemetry import (
    FLAG_APP_STALE,
    FLAG_BOOT,
    FLAG_ERROR,
    FLAG_GLITCH,
    FLAG_RESYNC,
    TelemetryRing,
    TelemetryWriter,
    offsets,
    row_writer,
)
from driver.timing import LoopTiming, format_table, status_line
from estimator.assembly import build_step as assemble
from estimator.control_step import ControlStep, Measurement
from estimator.mat3 import ZERO3
from estimator.params import HOME

log = logging.getLogger("driver.daemon")
#: samples streamed without anyone's command after which the start-up listen ends early
LISTEN_SAMPLES = 20
_NAN3 = (float("nan"),) * 3
_NEVER = 1 << 62  # [ns] / rows: a deadline that never comes


class Mode(enum.StrEnum):
    """What the loop is doing (the status line shows it)."""

    IDLE = "idle"  # constructed, not run
    WAITING = "waiting"  # for the encoder node's heartbeat
    RUNNING = "running"  # one ControlStep per encoder frame
    STALE = "stale"  # no fresh encoder sample beyond the stale limit: brakes zero
    STOPPED = "stopped"  # run() returned; the brakes are at zero


class Recorder(Protocol):
    """Something that runs beside the loop (e.g. a CAN logger): started before, stopped after."""

    def start(self) -> None: ...

    def stop(self) -> None: ...


def _stdout(line: str) -> None:
    print(line, flush=True)


def build_step(cfg: DaemonConfig, velocity=None) -> ControlStep:
    """The ControlStep the config describes: ``estimator.assembly.build_step``, the offline runner's
    assembly too, with the config's estimator, velocity filter and scene."""
    params = cfg.params()
    return assemble(params, make_observer(cfg, params), dt=cfg.dt,
                    velocity=make_velocity(cfg) if velocity is None else velocity,
                    controlled=cfg.controlled, scene=make_scene(cfg))


def same_state_shape(a: ControlStep, b: ControlStep) -> bool:
    """Can ``b`` continue from ``a``'s state? Both controlled (the still-joint guard wraps the
    observer only then) on the same estimator, velocity filter and kind of brake map."""
    return (a.controller is not None and b.controller is not None and a.estimator is b.estimator
            and a.compiled == b.compiled
            and a.velocity is b.velocity and type(a.brake_map) is type(b.brake_map))


class Daemon:
    """The control loop on ``bus`` with ``config`` (a DaemonConfig, a parsed TOML dict or a path)."""

    def __init__(self, bus: can.BusABC, config: DaemonConfig | dict | str | os.PathLike, *,
                 velocity=None, telemetry: str | os.PathLike | None = None,
                 recorders: Iterable[Recorder] = (), status: Callable[[str], None] | None = _stdout,
                 owns_bus: bool = False, warm_up: bool = True, app: AppPort | None = None) -> None:
        if isinstance(config, DaemonConfig):
            cfg = config
        elif isinstance(config, dict):
            cfg = parse_config(config)
        else:
            cfg = load_config(config)
        self.cfg = cfg
        self.bus = bus
        self.client = DeviceClient(bus, NodeIds(cfg.node_base), encoder_bits=cfg.encoder_bits,
                                   firmware=cfg.firmware, owns_bus=owns_bus, period=cfg.dt,
                                   offsets=cfg.params().encoder_offsets)
        self.client.spin = cfg.spin
        self.step = build_step(cfg, velocity)
        self.config_step = self.step
        #: the app endpoint's shared memory (None: no endpoint) and the step set_force renders with
        self.app = app
        self.app_step = self.scene_step({"type": "none"}) if app is not None else None
        if app is not None:
            app.app_step = self.app_step
        self.app_intent: Intent | None = None  # the intent the loop is acting on (None: the config's)
        self._app_force = None  # the desired force the app asks for (None: the step's scene decides)
        self._applied_seq: int | None = None  # a new intent's seq, until its first row is published
        self._app_deadline = _NEVER
        scn = cfg.scenario
        self.x_guess = scn.start if scn is not None else HOME
        self.timing = LoopTiming(cfg.dt, cfg.budget)
        self.ring = app.ring if app is not None else TelemetryRing(cfg.telemetry_capacity)
        path = telemetry if telemetry is not None else cfg.telemetry_path
        self.telemetry_path = None if path is None else Path(path)
        self.writer = TelemetryWriter(self.ring, self.telemetry_path, every=cfg.telemetry_every,
                                      callback=self._status_tick, callback_every=cfg.status_every,
                                      keep=cfg.telemetry_keep)
        self.recorders = list(recorders)
        self.say = status or (lambda line: None)
        self._stop = threading.Event()
        self.mode = Mode.IDLE
        self.stale_reason = ""
        self.stale_events = 0
        self.step_errors = 0
        self.cycles = 0
        self.rt_state: rt.RtState | None = None
        self._col_truth = offsets()["F_true"]
        self._row_counter = -1  # encoder counter of the newest telemetry row
        self._truth: tuple | None = None  # (counter, force) of a TRUTH frame ahead of its row
        self._row = -1
        self._write_row = row_writer(self.ring)
        # the loop's state between cycles (see _loop)
        self._state = None  # the ControlStep's state; None: re-initialise at the next sample
        self._got_any = False
        self._prev_arrival = 0
        self._last_fresh = self._timer_next = self._hb_deadline = 0
        self._period_ns = int(round(cfg.dt * 1e9))
        self._frame_timeout_ns = int(round(cfg.frame_timeout * 1e9))
        self._stale_ns = int(round(cfg.stale_limit * 1e9))
        self._t0 = 0.0
        self._snap = self.timing.snapshot()
        self._snap_t = 0.0
        self.client.on_truth = self._on_truth
        self.summary: dict = {}
        if warm_up:
            self.warm_up()
            if self.app_step is not None and self.app_step.controller is not None \
                    and self.config_step.controller is None:
                self.warm_up(step=self.app_step)  # the controller's first calls, before any app

    def scene_step(self, scene: dict) -> ControlStep:
        """A controlled ControlStep on this daemon's estimator and velocity filter rendering
        ``scene`` (the config's ``[scene]`` vocabulary, validated; ``none``: the desired force
        passed to each step). Called by the app endpoint's thread, never the loop."""
        params = self.cfg.params()
        base = self.config_step
        sc = replace(self.cfg, scene=scene)
        return assemble(params, base.estimator, dt=self.cfg.dt, velocity=base.velocity, controlled=True,
                        scene=make_scene(sc) if sc.controlled else None)

    # ------------------------------------------------------------------ control
    def stop(self) -> None:
        """Ask the loop to end (thread- and signal-safe); run() then shuts down cleanly."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def telemetry(self) -> dict[str, np.ndarray]:
        """The rows kept in memory (no telemetry path: the newest ``telemetry.keep``), one array per
        quantity."""
        return self.writer.arrays()

    def warm_up(self, n: int = 200, step: ControlStep | None = None) -> None:
        """Run the ControlStep on a synthetic motion around the start pose (no bus, nothing sent),
        so first-call costs (numba dispatch, caches) are paid before the first real frame.
        The step is pure, so this leaves no trace."""
        step, dt = step or self.step, self.cfg.dt
        x0 = self.x_guess
        th0 = step.kin.theta(*x0)
        state = step.initial_state(Measurement(0.0, th0), x0)
        for i in range(1, n):
            a = 0.02 * math.sin(2 * math.pi * 5.0 * i * dt)  # ±20 mrad, then still at the end
            th = (th0[0] + a, th0[1] - a, th0[2] + 0.5 * a) if i < n // 2 else th0
            try:
                state, _, _ = step.step(state, Measurement(i * dt, th))
            except Exception:  # a scene far from the start pose may fail here; the loop handles it
                state = step.initial_state(Measurement(i * dt, th), x0)

    # ------------------------------------------------------------------ run
    def run(self, n_cycles: int | None = None, duration: float | None = None) -> dict:
        """Run until ``n_cycles`` control cycles, ``duration`` s of wall time or :meth:`stop`.

        Returns the summary (timing statistics + counters). Raises NodeMissingError /
        FirmwareError at start-up; the brakes are left at zero current in every case."""
        cfg = self.cfg
        started: list[Recorder] = []
        self._t0 = time.monotonic()
        try:
            self.writer.start()
            for r in self.recorders:
                r.start()
                started.append(r)
            self.mode = Mode.WAITING
            self.client.wait_for_nodes(cfg.heartbeat_timeout, nodes=("encoder",))
            self._listen()
            self.rt_state = rt.apply(cfg.rt_priority or None, cfg.cpu)
            for w in self.rt_state.warnings:
                self.say(f"daemon: warning: {w}")
            try:
                self._loop(n_cycles, duration)
                self._drain_tail()
            finally:
                rt.restore(self.rt_state)
        finally:
            self.mode = Mode.STOPPED
            try:
                self.client.close()  # zero current, always
            finally:
                self.writer.close()
                for r in reversed(started):
                    try:
                        r.stop()
                    except Exception as err:  # one failing recorder must not hide the others
                        log.error("recorder %r failed to stop: %s", r, err)
                self.summary = self._summary()
        return self.summary

    def _loop(self, n_cycles: int | None, duration: float | None) -> None:
        """read → update → write, once per encoder frame; the timer fallback between frames."""
        cfg, client, timing = self.cfg, self.client, self.timing
        pc = time.perf_counter_ns
        start = pc()
        end = None if duration is None else start + int(duration * 1e9)
        self._hb_deadline = start + int(cfg.heartbeat_timeout * 1e9)
        self._last_fresh = start
        self._timer_next = start + self._frame_timeout_ns
        brake_seen = client.nodes["brake"]
        budget_half = timing.budget_ns // 2
        stop, idle, read = self._stop, rt.idle_collect, self._read
        app = self.app
        shared = app.ints if app is not None else None
        self.mode = Mode.RUNNING
        # a sample that came in while the daemon listened is the first one to answer (in lockstep the
        # device waits for it); its compute time starts now, not at its arrival
        pending = client.counter is not None
        if pending:
            client.arrival_ns = pc()
        while not stop.is_set():
            if pending or read():
                pending = False
                c = self._write(*self._update())
                if shared is not None:  # after the timing: the endpoint runs in the slack
                    shared[HEAD] = self._row + 1
                    if self._applied_seq is not None:  # the intent this row was computed under
                        shared[APPLIED] = self._applied_seq
                        self._applied_seq = None
                    if client.k >= shared[DUE]:
                        app.notify()  # type: ignore[union-attr]
                if client.conflict:
                    raise CommandConflictError(client.describe_conflict() + ": stopped, brakes at zero")
                if n_cycles is not None and self.cycles >= n_cycles:
                    break
                if c < budget_half:
                    idle()
            else:
                self._tick()
            if not brake_seen.seen and pc() > self._hb_deadline:
                client.raise_missing(("brake",), cfg.heartbeat_timeout)
            if end is not None and pc() >= end:
                break

    def _listen(self) -> None:
        """Watch the bus before the first command; another host commanding the device: refuse.
        A device that streams LISTEN_SAMPLES samples meanwhile with no command from anyone has no
        other host (a lockstep device only advances on commands): the daemon need not wait longer."""
        client, listen = self.client, self.cfg.listen
        end = time.monotonic() + listen
        seen0 = client.encoder_frames
        while not client.conflict and not self._stop.is_set():
            left = end - time.monotonic()
            if left <= 0 or (client.encoder_frames - seen0 >= LISTEN_SAMPLES and not client.foreign_commands):
                break
            client.poll(min(left, 0.01))
        if client.conflict:
            client.silent = True  # not even zero currents: that would disturb the host in control
            raise CommandConflictError(f"{client.describe_conflict()}: refusing to start (listened "
                                       f"{listen:g} s; this daemon sent nothing)")

    def _read(self) -> bool:
        """Wait for the next encoder frame until the timer fallback is due (True: a fresh sample)."""
        left = self._timer_next - time.perf_counter_ns()
        return self.client.wait_encoder(left * 1e-9 if left > 0 else 0.0)

    def _update(self) -> tuple:
        """One ControlStep on the sample just read: (measurement, command, telemetry, flags, delta).
        A failing step yields no command: zero current goes out and the next sample re-initialises."""
        client = self.client
        self._got_any = True
        st = client.status
        flags = FLAG_BOOT if st & ENC_STATUS_REBOOT else 0
        if st & ENC_STATUS_GLITCH:
            flags |= FLAG_GLITCH
        if self.mode is Mode.STALE:
            self._resume(client.arrival_ns - self._last_fresh)
        meas = Measurement(client.k * self.cfg.dt, client.theta)
        delta = client.delta
        if self.app is not None and (intent := self.app.poll()) is not None:  # the slot, once a cycle
            self._take(intent)
        fd = self._app_force
        if fd is not None and client.arrival_ns > self._app_deadline:
            fd = ZERO3  # the app went quiet: release the brakes rather than hold its last force
            flags |= FLAG_APP_STALE
        try:
            if self._state is None or delta == 0:
                self._state = self.step.initial_state(meas, self.x_guess)
                flags |= FLAG_RESYNC
                delta = 0
            self._state, cmd, tel = self.step.step(self._state, meas, fd)
        except Exception as err:
            self._step_failed(err)
            self._state, cmd, tel = None, None, None
            flags |= FLAG_ERROR
        return meas, cmd, tel, flags, delta

    def _take(self, intent: Intent) -> None:
        """Act on a new intent from the mailbox (its step, desired force and deadline)."""
        self.app_intent = intent
        # reported (APPLIED) once the row computed under it is published: a state message pairs the
        # newest row with the applied intent's kind, which must not run ahead of that row
        self._applied_seq = intent.seq
        step = intent.step
        if step is not self.step:
            if self._state is not None:
                self.x_guess = self._state.x  # re-initialise (if needed) from where the handle is
            if not same_state_shape(self.step, step):  # type: ignore[arg-type]
                self._state = None
            self.step = step  # type: ignore[assignment]
        self._app_force = None if intent.kind == SCENE else intent.force
        self._app_deadline = intent.stamp_ns + intent.stale_ns if intent.kind == FORCE else _NEVER

    def _write(self, meas: Measurement, cmd, tel, flags: int, delta: int) -> int:
        """Send the command, record the cycle's timing and its telemetry row; returns compute ns."""
        client = self.client
        cur = ZERO3 if cmd is None else cmd.current
        client.send_brake(cur)
        arrival = client.arrival_ns
        c = self.timing.record(arrival, time.perf_counter_ns(), delta)
        self.cycles += 1
        counter = client.counter
        if tel is not None:
            th, qd, x, fh, fd, tau = tel.theta, tel.theta_dot, tel.x, tel.F_hat, tel.F_d, cmd.tau
            fr = tel.F_disp
            xd = self._state.xdot  # type: ignore[union-attr]
        else:
            th, qd, x, fh, fd, tau, fr, xd = meas.theta, _NAN3, _NAN3, _NAN3, _NAN3, _NAN3, _NAN3, _NAN3
        self._row = self._write_row(
            t=meas.t, k=client.k, counter=counter, flags=flags, theta=th, theta_dot=qd, x=x, xdot=xd,
            F_hat=fh, F_d=fd, tau_cmd=tau, F_rendered=fr, current=cur, F_true=self._truth_row(counter),
            compute_us=c * 1e-3, period_us=(arrival - self._prev_arrival) * 1e-3 if delta == 1 else np.nan,
            F_hat_std=_NAN3 if tel is None or tel.F_hat_std is None else tel.F_hat_std,
            held=_NAN3 if tel is None or tel.held is None else tel.held)
        self._prev_arrival = arrival
        self._row_counter = counter
        self._last_fresh = arrival
        self._timer_next = arrival + self._frame_timeout_ns
        return c

    def _tick(self) -> None:
        """No frame before the timer fell due: past the stale limit the brakes go to zero (every
        tick, so the nodes' watchdogs do not trip); no ENCODER frame at all is an error."""
        now = time.perf_counter_ns()
        self.timing.timeouts += 1
        self._timer_next = max(self._timer_next + self._period_ns, now)
        if now - self._last_fresh > self._stale_ns:
            if self.mode is not Mode.STALE:
                self._enter_stale(now - self._last_fresh, self._got_any)
            self.client.zero_brakes()
        if not self._got_any and now > self._hb_deadline:
            ids = self.client.ids
            raise NodeMissingError(
                f"the encoder node (0x{ids.heartbeat_encoder:03X}) sends heartbeats but no "
                f"ENCODER frame (0x{ids.encoder:03X}) arrived within {self.cfg.heartbeat_timeout:g} s")

    def _drain_tail(self, max_frames: int = 50) -> None:
        """Frames already received after the last cycle (its TRUTH frame) still reach the telemetry."""
        for _ in range(max_frames):
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            self.client.handle(msg)

    # ------------------------------------------------------------------ events (rare; may print)
    def _enter_stale(self, gap_ns: int, got_any: bool) -> None:
        self.mode = Mode.STALE
        self.stale_events += 1
        what = "no fresh encoder sample" if got_any else "no encoder sample yet"
        self.stale_reason = (f"{what} for {gap_ns / 1e6:.1f} ms (limit {self.cfg.stale_limit * 1e3:g} ms): "
                             "brakes zero")
        self.timing.forget_period()
        self.client.resync()
        self.say(f"daemon: STALE: {self.stale_reason}")

    def _resume(self, gap_ns: int) -> None:
        self.mode = Mode.RUNNING
        self.say(f"daemon: encoder data back after {gap_ns / 1e6:.1f} ms: control resumed")
        self.stale_reason = ""

    def _step_failed(self, err: Exception) -> None:
        self.step_errors += 1
        if self.step_errors == 1 or self.step_errors % 1000 == 0:
            log.error("ControlStep failed (%d so far): %s: %s — zero current sent, state re-initialised",
                      self.step_errors, type(err).__name__, err, exc_info=self.step_errors == 1)

    def _on_truth(self, force, counter: int) -> None:
        """TRUTH of a sample: patch its row if written, else keep it for the row being computed."""
        if counter == self._row_counter and self._row >= 0:
            self.ring.patch(self._row, self._col_truth, force[0], force[1], force[2])
        else:
            self._truth = (counter, force)

    def _truth_row(self, counter: int):
        t = self._truth
        return t[1] if t is not None and t[0] == counter else _NAN3

    # ------------------------------------------------------------------ status
    def _status_tick(self) -> None:
        """Called by the writer thread every status_every s."""
        snap = self.timing.snapshot()
        now = time.monotonic()
        window = snap.minus(self._snap)
        seconds = now - (self._snap_t or self._t0)
        self._snap, self._snap_t = snap, now
        mode = self.mode.value.upper() if self.mode is Mode.STALE else self.mode.value
        line = f"daemon: {now - self._t0:7.1f} s {mode:<8} {status_line(window, seconds)}"
        if self.mode is Mode.STALE:
            line += f"  ({self.stale_reason})"
        self.say(line)

    def _summary(self) -> dict:
        s = self.timing.summary()
        s.update({
            "stale_events": self.stale_events,
            "reboots_noticed": self.client.reboots,
            "telemetry_rows": self.writer.rows_written,
            "telemetry_dropped": self.writer.dropped,
            "telemetry_forgotten": self.writer.forgotten,
            "send_errors": self.client.send_errors,
            "step_errors": self.step_errors,
            "client": self.client.counters(),
            "rt": None if self.rt_state is None else {
                "fifo": self.rt_state.fifo, "cpu": self.rt_state.cpu, "warnings": self.rt_state.warnings},
        })
        if self.writer.error is not None:
            s["telemetry_error"] = repr(self.writer.error)
        return s

    def table(self) -> str:
        return format_table(self.summary or self._summary())


__all__ = ["Daemon", "Recorder", "build_step"]
