"""One emulated device on a python-can bus: plant + operator + encoder node + brake node.

Timeline of sample k (t_k = k·dt), the same for both clocks:

1. ``begin()`` sends sample 0: the nodes' BOOT heartbeats and ENCODER(θ(t_0)).
2. The clock waits (real-time: until the next wall-clock deadline; lockstep: until a frame on this
   device's BRAKE_CMD ID arrives — valid or not: a rejected frame is still the host's answer, a
   dropped one costs the timeout — or the timeout passes). Frames received meanwhile go to the
   brake node at sample k.
3. ``_tick``: scheduled/random node reboots; the brake node's sample k (watchdog, currents,
   brake torque magnitudes u, status/heartbeat frames); the plant integrates [t_k, t_k+1] with
   the brake torque held (zero-order hold); the truth row k is recorded; k += 1; the encoder node
   makes ENCODER(θ(t_k+1)) (and TRUTH if enabled).
4. ``clock.release()``: lockstep at once, real time at the wall-clock deadline (the computation ran
   ``lead`` ahead of it); then the frames go out, the encoder node's first, the brake node's after.

So in lockstep the host's answer to ENCODER k is applied over [t_k, t_k+1], exactly like the offline
runner. The device records, per sample, (t, x, θ, θ̇, true user force, applied brake torque, coil
currents, torque magnitudes) in memory (``truth()``).

A ``WorkspaceError`` from the plant is reported loudly — logged at ERROR, both nodes go to FAULT
(heartbeat at once), the brakes drop to zero, ENCODER frames stop — and never clamped; the emulator
keeps sending heartbeats so the host sees the fault. ``error`` holds the exception.
"""

from __future__ import annotations

import copy
import logging
import threading
import time
from collections import deque
from collections.abc import Sequence

import can
import numpy as np

from driver.bus.rt import idle_collect
from driver.protocol import NodeIds, Truth, encode_truth
from estimator.device_file import plant_params
from estimator.kinematics import WorkspaceError
from estimator.mat3 import Vec3
from estimator.params import PAPER, DeviceParams
from estimator.scenario import Scenario, paper_scenarios

from .brake import brake_for_scenario
from .brake_node import BrakeModel, BrakeNode
from .clock import Clock, LockstepClock, RealTimeClock, make_clock
from .encoder_node import EncoderNode, Frame
from .faults import FaultConfig, FaultInjector
from .operator import Operator
from .plant import Plant

log = logging.getLogger("firmware_sim.emulator")

_TRUTH_MAX = 32.767  # N, the TRUTH frame's range
_MAX_BLOCK = 0.05  # s; longest blocking receive, so stop() is seen promptly


def apply_brakes(plant: Plant, dt: float, operator: Operator, u: Vec3) -> Vec3:
    """Integrate one sample with brake torque magnitudes u ≥ 0; returns the signed joint torque applied.

    The ONE place the brake magnitudes become a plant input. ``Plant.step_brakes`` does stick–slip:
    a sliding joint gets −sign(θ̇_i)·u_i, a still joint whatever |τ_i| ≤ u_i holds it.
    """
    plant.step_brakes(dt, operator, u)
    return plant.brake_torque


def default_brake(scn: Scenario, params: DeviceParams) -> BrakeModel:
    """The brake the offline runner uses too, so HIL and offline results agree."""
    return brake_for_scenario(scn.hysteresis, params)


def resolve_scenario(scenario: int | str | Scenario) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    table = paper_scenarios()
    for key in (scenario, _maybe_int(scenario)):
        if key in table:
            return table[key]
    raise ValueError(f"unknown scenario {scenario!r}: expected one of {', '.join(map(str, table))}")


def _maybe_int(v: object) -> object:
    try:
        return int(v)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        return v


TRUTH_KEYS = ("t", "x", "theta", "theta_dot", "F_user", "tau_brake", "currents", "u")


class Emulator:
    """The device. ``bus`` is any ``can.BusABC``; the caller owns it (the emulator never shuts it down)."""

    def __init__(
        self,
        bus: can.BusABC,
        scenario: int | str | Scenario = 1,
        *,
        params: DeviceParams | None = None,
        ids: NodeIds | None = None,
        clock: str | Clock = "lockstep",
        lockstep_timeout: float = 0.1,
        truth_frames: bool = False,
        faults: FaultConfig | None = None,
        brake: BrakeModel | None = None,
        watchdog: float = 0.005,
        encoder_bits: int | None = None,
        encoder_offsets: Sequence[float] = (0.0, 0.0, 0.0),
        boot_samples: int = 10,
        record: bool | int = True,
    ) -> None:
        self.bus = bus
        self.scenario = scn = resolve_scenario(scenario)
        if params is None:
            params = PAPER if scn.gravity else PAPER.without_gravity()
        # ``params`` is the device (a device file's); the scenario's ``plant`` makes the truth differ
        self.params = params = plant_params(params, scn.plant, f"scenario {scn.id!r}")
        self.dt = dt = scn.dt
        self.ids = ids or NodeIds()
        self.clock: Clock = make_clock(clock, dt, lockstep_timeout) if isinstance(clock, str) else clock
        self.realtime = isinstance(self.clock, RealTimeClock)
        w = int(round(watchdog / dt))
        if not w >= 1:
            raise ValueError(f"watchdog period {watchdog!r} s is shorter than one sample ({dt} s)")
        fw = (faults or FaultConfig()).firmware  # a non-conforming firmware, on purpose
        w = fw.watchdog_samples or w
        self.plant = Plant(params, scn.start, substeps=scn.plant_substeps)
        hand = scn.hand
        self.operator = Operator(scn.force, hand.stiffness, hand.damping, hand.rest or scn.start)
        bits = params.encoder_bits if encoder_bits is None else encoder_bits
        # the mounting offsets: the device's (its file's, which the host subtracts) + the sub-count ones
        if len(encoder_offsets) != 3:
            raise ValueError(f"encoder offsets: expected 3 angles [rad], got {encoder_offsets!r}")
        offs = tuple(float(o) + p for o, p in zip(encoder_offsets, params.encoder_offsets, strict=True))
        self.encoder = EncoderNode(self.ids, bits, offs, boot_samples, hb_every=fw.heartbeat_every)
        if brake is None:
            brake = default_brake(scn, params)
        self.brake = BrakeNode(self.ids, params, brake, watchdog_samples=w, boot_samples=boot_samples,
                               hb_every=fw.heartbeat_every, accept_stale=fw.accept_stale,
                               ignore_crc=fw.ignore_crc)
        self.faults = FaultInjector(faults)
        self.truth_frames = bool(truth_frames)
        maxlen = None if record is True else (0 if record is False else int(record))
        self._rows: deque = deque(maxlen=maxlen)
        self.k = 0
        self.error: WorkspaceError | None = None
        self.thread_error: BaseException | None = None
        self.tx_frames = self.rx_frames = self.tx_errors = 0
        self._tx_error_logged = False
        self._begun = False
        self._wall0 = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._reboots: deque[str] = deque()  # reboots asked for from another thread (request_reboot)

    # ------------------------------------------------------------------ public driving API
    @property
    def t(self) -> float:
        """Device time of the current sample [s]."""
        return self.k * self.dt

    def begin(self) -> None:
        """Boot the device and send sample 0 (idempotent; run_for/start call it)."""
        if self._begun:
            return
        self._begun = True
        # the first integration loads the plant's compiled kernels (~15-40 ms): do it now, on a
        # copy, so sample 1 is not late by it (the operator is stateless)
        apply_brakes(copy.deepcopy(self.plant), self.dt, self.operator, (0.0, 0.0, 0.0))
        self._wall0 = time.perf_counter()
        self.clock.start()
        self._send(self._sample())

    def run_for(self, n_samples: int) -> int:
        """Advance ``n_samples`` samples in the caller's thread, with the clock's waiting; returns n."""
        self.begin()
        for _ in range(n_samples):
            self._cycle()
        return n_samples

    def start(self, duration: float | None = None) -> Emulator:
        """Run in a background thread until ``stop()`` (or ``duration`` seconds of device time)."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        n = None if duration is None else int(round(duration / self.dt))
        self._thread = threading.Thread(target=self._run, args=(n,), name="emulator", daemon=True)
        self._thread.start()
        return self

    def request_reboot(self, node: str = "both") -> None:
        """Power-cycle ``node`` ("encoder", "brake" or "both") at the next sample. Thread- and
        signal-safe: the sample's own thread does it (``haptics sim`` on SIGUSR1, the conformance kit)."""
        if node not in ("encoder", "brake", "both"):
            raise ValueError(f"node must be encoder, brake or both, got {node!r}")
        self._reboots.append(node)

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning("emulator thread did not stop within %.1f s", timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> bool:
        """Join the background thread (e.g. after ``start(duration)``); True once it has ended."""
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self, n: int | None) -> None:
        try:
            self.begin()
            stop = self._stop
            done = 0
            while not stop.is_set() and (n is None or done < n):
                self._cycle(stop)
                done += 1
        except BaseException as err:  # a crash must not vanish with the thread
            self.thread_error = err
            log.exception("emulator thread crashed")

    # ------------------------------------------------------------------ truth
    def truth(self) -> dict[str, np.ndarray]:
        """The recorded samples: t (n,), and x, θ, θ̇, F_user, τ_brake (signed), currents, u (n, 3)."""
        rows = list(self._rows)
        if not rows:
            return {k: np.zeros((0,) if k == "t" else (0, 3)) for k in TRUTH_KEYS}
        out = {"t": np.array([r[0] for r in rows])}
        for i, key in enumerate(TRUTH_KEYS[1:], start=1):
            out[key] = np.array([r[i] for r in rows], dtype=float)
        return out

    def stats(self) -> dict:
        return {
            "k": self.k, "t": self.t, "clock": self.clock.name, "tx_frames": self.tx_frames,
            "rx_frames": self.rx_frames, "tx_errors": self.tx_errors,
            "brake": self.brake.counters(), "encoder_reboots": self.encoder.reboots,
            "clock_stats": self.clock.stats.as_dict(), "faults": self.faults.stats(),
            "error": None if self.error is None else str(self.error),
        }

    # ------------------------------------------------------------------ one sample
    def _now(self) -> float:
        """Device time for fault delays: wall time in real time, sample time in lockstep."""
        return time.perf_counter() - self._wall0 if self.realtime else self.k * self.dt

    def _cycle(self, stop: threading.Event | None = None) -> None:
        """One sample: wait for the clock, compute, then send the frames when the clock releases them."""
        clock = self.clock
        clock.wait(self._poll)
        if stop is not None and stop.is_set():
            return
        frames = self._tick()
        clock.release()
        self._send(frames)
        idle_collect()  # in the slack after the send, where it delays no frame (`haptics sim` turns gc off)

    def _tick(self) -> list[Frame]:
        """Sample k's computation (nothing sent): returns sample k+1's frames, ENCODER first."""
        dt, k = self.dt, self.k
        self._release_due()
        for node in self.faults.reboots_due(k * dt, dt):
            log.warning("fault injection: %s node reboots at t = %.3f s", node, k * dt)
            (self.encoder if node == "encoder" else self.brake).reboot()
        while self._reboots:
            node = self._reboots.popleft()
            log.warning("%s node%s reboot%s at t = %.3f s (requested)", node, "s" if node == "both" else "",
                        "" if node == "both" else "s", k * dt)
            for n in (("encoder", "brake") if node == "both" else (node,)):
                (self.encoder if n == "encoder" else self.brake).reboot()
        cur, u, brake_frames = self.brake.tick(dt)
        if self.error is None:
            plant, op = self.plant, self.operator
            ps = plant.state
            theta, qd = plant.joint_state()
            F = op.force(ps.t, ps.x, ps.xdot)
            try:
                tau = apply_brakes(plant, dt, op, u)
            except WorkspaceError as err:
                self._workspace_fault(err)
            else:
                self._rows.append((ps.t, ps.x, theta, qd, F, tau, cur, u))
        self.k = k + 1
        frames = self._sample()
        frames += brake_frames
        return frames

    def _sample(self) -> list[Frame]:
        """The encoder node's frames (and TRUTH) at the current sample."""
        ok = self.error is None
        theta = self.plant.joint_state()[0] if ok else None
        frames, counter = self.encoder.tick(theta, self.faults)
        if counter is not None and self.truth_frames:
            ps = self.plant.state
            F = self.operator.force(ps.t, ps.x, ps.xdot)
            m = _TRUTH_MAX
            F = (min(max(F[0], -m), m), min(max(F[1], -m), m), min(max(F[2], -m), m))
            frames.append((self.ids.truth, encode_truth(Truth(F, counter))))
        return frames

    def _workspace_fault(self, err: WorkspaceError) -> None:
        self.error = err
        log.error("DEVICE FAULT at t = %.4f s: %s — brakes off, encoder stopped, heartbeats say FAULT",
                  self.k * self.dt, err)
        self.encoder.fault()
        self.brake.fault()

    # ------------------------------------------------------------------ bus I/O
    def _send(self, frames: list[Frame]) -> None:
        if not frames:
            return
        tx = self.faults.tx
        now = self._now() if tx.cfg.active else 0.0
        for can_id, data in frames:
            msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
            if tx.cfg.active:
                for m in self.faults.outgoing(msg, now):
                    self._bus_send(m)
            else:
                self._bus_send(msg)

    def _bus_send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
            self.tx_frames += 1
        except can.CanError as err:
            self.tx_errors += 1
            if not self._tx_error_logged:  # once, not 1000 times a second
                log.warning("bus send failed (%s); counting further failures silently", err)
                self._tx_error_logged = True

    def _release_due(self) -> bool:
        """Send/deliver frames whose fault delay has passed; True if a brake command was delivered."""
        if self.faults.next_release() is None:
            return False
        now = self._now()
        for m in self.faults.tx.due(now):
            self._bus_send(m)
        got = False
        for m in self.faults.rx.due(now):
            got |= self._deliver(m)
        return got

    def _deliver(self, msg: can.Message) -> bool:
        """Hand one received frame to the brake node; True if it was on the BRAKE_CMD ID."""
        if msg.is_error_frame:
            return False
        return self.brake.handle_frame(msg.arbitration_id, msg.data, msg.is_remote_frame,
                                       msg.is_extended_id) != "other"

    def _poll(self, timeout: float) -> bool:
        """Receive and handle frames for up to ``timeout`` s; return at the first BRAKE_CMD (True)."""
        end = time.perf_counter() + timeout
        rx, recv, stop = self.faults.rx, self.bus.recv, self._stop
        while True:
            if self._release_due():
                return True
            if stop.is_set():
                return True  # ends a lockstep wait at once; _run checks the flag
            left = min(end - time.perf_counter(), _MAX_BLOCK)
            if self.realtime:
                nr = self.faults.next_release()
                if nr is not None:
                    left = min(left, nr - self._now())
            msg = recv(timeout=max(left, 0.0))
            if msg is not None:
                self.rx_frames += 1
                if rx.cfg.active:
                    got = False
                    for m in self.faults.incoming(msg, self._now()):
                        got |= self._deliver(m)
                else:
                    got = self._deliver(msg)
                if got:
                    return True
                continue  # drain whatever else is queued before giving up
            if time.perf_counter() >= end:
                return False


__all__ = ["Emulator", "LockstepClock", "RealTimeClock", "apply_brakes", "default_brake", "resolve_scenario",
           "TRUTH_KEYS"]
