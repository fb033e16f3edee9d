"""Emulated brake-current node: validates BRAKE_CMD frames, drives the brake model, watchdog.

Validation of a frame on the node's BRAKE_CMD ID (standard 11-bit), in this order — the first
failure is the reason it is counted under, and a rejected frame is never applied:

``dlc``       not 8 data bytes (a remote frame counts here too)
``checksum``  CRC-8 mismatch                      (both from ``decode_brake_cmd``)
``range``     a current above the wire maximum
``stale``     counter not ahead of the last accepted one by 1..127 (``counter_is_fresh``)

While the node boots (its first ``boot_samples`` ≥ 1 samples after a (re)boot) or after a latched
fault, commands are ``ignored`` (counted separately, not as rejected), like a CANopen node outside
its operational state.

**Watchdog** (sample based, so it is exact in lockstep): a command accepted while the node is at
sample n arms it; at sample j the node applies the held setpoint while j − n < W and zero currents
from j − n = W on (W = ``watchdog_samples``, 5 = 5 ms at 1 kHz). So with the last command at
sample k, the currents are zero from sample k + W on; FAULT_WATCHDOG is set, the watchdog state is
EXPIRED and the heartbeat says FAULT (sent at once). The next accepted command recovers: applied in
the same sample, state OPERATIONAL again. On expiry the counter history is forgotten so that a
restarted host (counter from 0) is accepted; a frame delayed by more than W samples could therefore
be accepted once — acceptable, it carries a valid checksum and is superseded at the next sample.

Setpoints above the node's ``brake_max_current`` (but within the wire range) are accepted and
clipped by the coil driver, with FAULT_OVERCURRENT set in BRAKE_STATUS while it lasts.

**Command conflict** (two hosts sending): CAN frames carry no sender, but two command streams
interleave their counters: accepted and stale frames alternate. With at least ``CONFLICT_STALE``
stale/duplicate rejections that come right after an accepted command within the last
``CONFLICT_WINDOW`` samples, BRAKE_STATUS carries FAULT_CONFLICT (the rejections also climb in the
heartbeat). A single host's rare duplicate (a bus fault) stays below it, and so does a burst of
old frames released at once by a delaying link (they follow each other, not accepted ones).

``accept_stale`` and ``ignore_crc`` break the protocol on purpose (firmware_sim/faults.py
``[firmware]``), for the conformance kit (tools/conformance) to catch.
"""

from __future__ import annotations

from collections import deque
from typing import Protocol

from driver.protocol import (
    CURRENT_LSB,
    FAULT_CONFLICT,
    FAULT_OVERCURRENT,
    FAULT_REJECTED,
    FAULT_WATCHDOG,
    NODE_BOOT,
    NODE_FAULT,
    NODE_OPERATIONAL,
    WATCHDOG_EXPIRED,
    WATCHDOG_OK,
    WATCHDOG_WAITING,
    BrakeStatus,
    FrameError,
    Heartbeat,
    NodeIds,
    counter_is_fresh,
    crc8_j1850,
    decode_brake_cmd,
    encode_brake_status,
    encode_heartbeat,
)
from estimator.mat3 import ZERO3, Vec3
from estimator.params import PAPER, DeviceParams

from .encoder_node import FW_VERSION, Frame

#: rejection reasons, in the order they are checked
REASONS = ("dlc", "checksum", "range", "stale")
#: stale/duplicate rejections right after an accepted command, within this many samples, that the
#: node reports as a command conflict
CONFLICT_WINDOW, CONFLICT_STALE = 100, 10


class BrakeModel(Protocol):
    """Coil current → brake torque magnitude (the Preisach brake in firmware_sim/brake.py fits this)."""

    def reset(self) -> None: ...

    def step(self, currents: Vec3, dt: float) -> Vec3:
        """Torque magnitudes [N·m] ≥ 0 over the next ``dt`` for the coil currents [A]."""
        ...


class LinearBrake:
    """Ideal brake: τ = brake_max_torque · I / brake_max_current, clipped to [0, brake_max_torque]."""

    def __init__(self, params: DeviceParams = PAPER) -> None:
        if not params.brake_max_current > 0 or not params.brake_max_torque >= 0:
            raise ValueError("LinearBrake needs brake_max_current > 0 and brake_max_torque ≥ 0")
        self.gain = params.brake_max_torque / params.brake_max_current  # [N·m/A]
        self.max = params.brake_max_torque

    def reset(self) -> None:
        pass

    def step(self, currents: Vec3, dt: float) -> Vec3:
        k, m = self.gain, self.max
        return (min(max(k * currents[0], 0.0), m), min(max(k * currents[1], 0.0), m),
                min(max(k * currents[2], 0.0), m))


class BrakeNode:
    def __init__(self, ids: NodeIds | None = None, params: DeviceParams = PAPER,
                 brake: BrakeModel | None = None, watchdog_samples: int = 5, boot_samples: int = 10,
                 status_every: int = 10, hb_every: int = 100, fw: tuple[int, int, int] = FW_VERSION,
                 accept_stale: bool = False, ignore_crc: bool = False) -> None:
        w = watchdog_samples
        if isinstance(w, bool) or not isinstance(w, int) or w < 1:
            raise ValueError(f"watchdog must be ≥ 1 sample, got {watchdog_samples!r}")
        if boot_samples < 1 or status_every < 1 or hb_every < 1:
            raise ValueError("boot_samples, status_every and hb_every must be ≥ 1")
        self.ids = ids or NodeIds()
        self.max_current = float(params.brake_max_current)
        self.brake = brake if brake is not None else LinearBrake(params)
        self.W = watchdog_samples
        self.boot_samples = int(boot_samples)
        self.status_every = int(status_every)
        self.hb_every = int(hb_every)
        self.fw = fw
        self.accept_stale = bool(accept_stale)  # a firmware fault (the protocol says: reject)
        self.ignore_crc = bool(ignore_crc)  # a firmware fault too
        self.rejected = dict.fromkeys(REASONS, 0)
        self.accepted = 0
        self.ignored = 0
        self.trips = 0
        self.reboots = -1
        self.reboot()

    # ------------------------------------------------------------------ life cycle
    def reboot(self) -> None:
        """Power-cycle: zero currents, forget setpoint and counter, BOOT; counters since boot reset."""
        self.brake.reset()
        self.n = 0
        self.state = NODE_BOOT
        self.latched = False
        self.setpoint: Vec3 = ZERO3
        self.currents: Vec3 = ZERO3  # applied in the last sample
        self.last_counter: int | None = None
        self.last_valid: int | None = None
        self.watchdog = WATCHDOG_WAITING
        self.rejected_total = 0  # since boot (the heartbeat's count)
        self._rejected_since_status = False
        self._stale_at: deque[int] = deque(maxlen=CONFLICT_STALE)  # samples of the latest such rejections
        self._last_verdict_ok = False  # was the last frame on the BRAKE_CMD ID accepted?
        self._announce = True
        self.reboots += 1

    def fault(self) -> None:
        """Latched fault (the device is broken, e.g. the plant left the workspace): zero until reboot."""
        self.latched = True
        if self.state != NODE_FAULT:
            self.state = NODE_FAULT
            self._announce = True

    # ------------------------------------------------------------------ frames in
    def handle_frame(self, arbitration_id: int, data: bytes | bytearray, is_remote: bool = False,
                     is_extended: bool = False) -> str:
        """Validate one received frame; returns "ok", a reason from REASONS, "ignored" or "other"."""
        if arbitration_id != self.ids.brake_cmd or is_extended:
            return "other"
        if self.n < self.boot_samples or self.latched:
            self.ignored += 1
            return "ignored"
        if is_remote:
            reason = "dlc"
        else:
            try:
                cmd = decode_brake_cmd(self._crc_fixed(bytes(data)) if self.ignore_crc else bytes(data))
            except FrameError as err:
                reason = err.reason
            else:
                if self.accept_stale or counter_is_fresh(self.last_counter, cmd.counter):
                    self._last_verdict_ok = True
                    self.setpoint = cmd.currents
                    self.last_counter = cmd.counter
                    self.last_valid = self.n
                    self.accepted += 1
                    return "ok"
                reason = "stale"
                if self._last_verdict_ok:  # accepted, stale, ...: the signature of two streams
                    self._stale_at.append(self.n)
        self._last_verdict_ok = False
        self.rejected[reason] += 1
        self.rejected_total += 1
        self._rejected_since_status = True
        return reason

    @staticmethod
    def _crc_fixed(data: bytes) -> bytes:
        """The frame as if its checksum were right (the ``ignore_crc`` firmware fault)."""
        return data[:7] + bytes((crc8_j1850(data[:7]),)) if len(data) == 8 else data

    @property
    def conflict(self) -> bool:
        """Two command streams, by their counters (module docstring)."""
        st, n = self._stale_at, self.n
        return (len(st) == CONFLICT_STALE and n - st[0] < CONFLICT_WINDOW
                and self.last_valid is not None and n - self.last_valid < CONFLICT_WINDOW)

    # ------------------------------------------------------------------ one sample
    def tick(self, dt: float) -> tuple[Vec3, Vec3, list[Frame]]:
        """Sample n: watchdog, coil currents, brake torque. Returns (currents [A], |τ| [N·m], frames)."""
        if self.state == NODE_BOOT and self.n >= self.boot_samples:
            self._set_state(NODE_OPERATIONAL)
        if self.latched or self.last_valid is None:
            cur = ZERO3
        elif self.n - self.last_valid >= self.W:
            if self.watchdog != WATCHDOG_EXPIRED:
                self.watchdog = WATCHDOG_EXPIRED
                self.trips += 1
                self.last_counter = None
                self._set_state(NODE_FAULT)
            cur = ZERO3
        else:
            if self.watchdog == WATCHDOG_EXPIRED:
                self._set_state(NODE_OPERATIONAL)
            self.watchdog = WATCHDOG_OK
            m = self.max_current
            sp = self.setpoint
            cur = (min(sp[0], m), min(sp[1], m), min(sp[2], m))
        self.currents = cur
        torque = self.brake.step(cur, dt)
        out: list[Frame] = []
        if self.n % self.status_every == 0:
            out.append((self.ids.brake_status, encode_brake_status(self.status())))
            self._rejected_since_status = False
        if self._announce or self.n % self.hb_every == 0:
            out.append(self.heartbeat())
            self._announce = False
        self.n += 1
        return cur, torque, out

    def _set_state(self, state: int) -> None:
        if self.state != state:
            self.state = state
            self._announce = True

    def status(self) -> BrakeStatus:
        f = 0
        if self.watchdog == WATCHDOG_EXPIRED:
            f |= FAULT_WATCHDOG
        if self._rejected_since_status:
            f |= FAULT_REJECTED
        if not self.latched and self.watchdog == WATCHDOG_OK and max(self.setpoint) > self.max_current:
            f |= FAULT_OVERCURRENT
        if self.conflict:
            f |= FAULT_CONFLICT
        # "measured" current: the model's coil current if it has one (coil lag), else the driven one
        measured = getattr(self.brake, "coil_current", self.currents)
        return BrakeStatus(measured, f, self.watchdog)

    def heartbeat(self) -> Frame:
        return self.ids.heartbeat_brake, encode_heartbeat(Heartbeat(self.state, self.fw, self.rejected_total))

    def counters(self) -> dict:
        return {"accepted": self.accepted, "ignored": self.ignored, "watchdog_trips": self.trips,
                "reboots": self.reboots, **{f"rejected_{r}": n for r, n in self.rejected.items()}}


#: samples a node spends booting before it is operational (the emulator's default)
DEFAULT_BOOT_SAMPLES = 10


class CommandedBrake:
    """A brake model as the host's commands reach it through the brake node, for runs without a bus
    (the offline runner): nothing applied while the node boots (its first ``boot_samples``
    samples), then the setpoints on the wire's ``CURRENT_LSB`` grid. With it an offline run equals a
    lockstep run through the bus sample for sample (tests/test_hil_scenarios.py)."""

    def __init__(self, brake: BrakeModel, boot_samples: int = DEFAULT_BOOT_SAMPLES) -> None:
        self.brake = brake
        self.boot = int(boot_samples)
        self.n = 0

    def reset(self) -> None:
        self.brake.reset()
        self.n = 0

    def step(self, currents: Vec3, dt: float) -> Vec3:
        if self.n < self.boot:
            currents = (0.0, 0.0, 0.0)
        else:
            lsb = CURRENT_LSB
            currents = (round(currents[0] / lsb) * lsb, round(currents[1] / lsb) * lsb,
                        round(currents[2] / lsb) * lsb)
        self.n += 1
        return self.brake.step(currents, dt)
