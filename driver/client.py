"""Device client: the host's view of one device (encoder node + brake node) on a python-can bus.

* :meth:`DeviceClient.wait_for_nodes` waits for the nodes' heartbeats and checks their firmware;
  after the timeout it raises :class:`NodeMissingError` naming the node (and its CAN ID) that was
  not heard. A firmware whose major version differs from the expected one, or that is older,
  raises :class:`FirmwareError`. Once a node is identified, a heartbeat naming an incompatible
  firmware is counted (``bad_frames``) and ignored until ``FW_CONFIRM`` in a row name the same
  one (a real firmware change after a reboot) — heartbeats carry no checksum, and one corrupted or
  foreign frame must not stop the loop.
* The latest encoder sample is in :attr:`theta` (rad: the wire counts through the host decode of
  ``driver.protocol.decode_angles``, half-count corrected, the same as the offline runner's),
  :attr:`counter`, :attr:`status`, :attr:`k` (sample number since the first one seen, advanced by
  the counter, so a lost frame advances it by two), :attr:`delta` (the counter advance of the last
  fresh sample: 1 normally, > 1 after lost frames, 0 for the first sample and after a resync) and
  :attr:`arrival_ns` (``perf_counter_ns`` when it was received). Frames with an old or repeated
  counter are discarded and counted (``stale_frames``) — after a gap too (:meth:`resync`), unless
  the gap was long enough for the counter to have lapped. An encoder node reboot (its frames flagged
  ENC_STATUS_REBOOT again, the counter restarting) is a resync, as is a BOOT heartbeat from a node
  that had been up (``reboots`` counts both nodes). A sample the node flags ENC_STATUS_GLITCH
  keeps its time but not its angles: :attr:`theta` holds the last good reading (``glitches``).
* :meth:`send_brake` sends BRAKE_CMD with the protocol's counter and CRC (the codec); a current
  that cannot be encoded (NaN, negative, above 2 A) is replaced by zero and counted, never sent.
  The hot path reuses one ``can.Message``.
* BRAKE_STATUS (:attr:`brake_status`) and TRUTH frames (simulator only: :attr:`truth`, and the
  :attr:`on_truth` callback with (force, counter)) are tracked.
* **Another host.** A valid BRAKE_CMD frame (DLC, CRC, range) on this device's ID that this client
  did not send (the transports deliver other senders' frames, never one's own) is counted in
  :attr:`foreign_commands` (:attr:`foreign_counters`: the last few counters; a frame that is not a
  valid command, e.g. bus noise, only in ``bad_frames``); BRAKE_STATUS frames with FAULT_CONFLICT
  (and FAULT_REJECTED, a defined watchdog state and only defined fault bits: a status carries no
  checksum), the node's own report of two command streams, in :attr:`conflict_reports` (the longest
  run of consecutive ones, so one corrupted status is not a report). :attr:`conflict` says whether either
  is evidence: ``FOREIGN_MIN`` valid foreign commands, or ``CONFLICT_MIN`` reports in a row. The
  daemon refuses to start, or stops, on it (driver/daemon.py).
* ``offsets`` (a device file's encoder offsets [rad], what each encoder reads at θ = 0) are
  subtracted from the decoded angles; ``clock`` (default ``time.perf_counter_ns``) is the arrival
  time of a frame, which a log replay sets to the recorded timestamps.
* A context manager; :meth:`close` ALWAYS sends zero-current commands first (``zero_repeats``
  of them; only a :attr:`silent` client, one that found another host in control, sends none)
  of them), keeps reading for ``linger`` s (so a TCP transport delivers them), then shuts the
  bus down if the client owns it.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

from driver.protocol import (
    ENC_STATUS_GLITCH,
    ENC_STATUS_REBOOT,
    FAULT_CONFLICT,
    FAULT_REJECTED,
    NODE_BOOT,
    BrakeCommand,
    BrakeStatus,
    FrameError,
    NodeIds,
    counter_is_fresh,
    decode_angles,
    decode_brake_cmd,
    decode_brake_status,
    decode_encoder,
    decode_heartbeat,
    decode_truth,
    encode_brake_cmd,
)
from estimator.mat3 import ZERO3, Vec3

log = logging.getLogger("driver.client")

NODES = ("encoder", "brake")
#: heartbeats in a row that must name the same incompatible firmware before an identified node is refused
FW_CONFIRM = 3
#: valid BRAKE_CMD frames from another sender, or node conflict reports in a row, that count as evidence
#: of another host (one stray frame, a fuzzer's or a corrupted one, is not). The reports must outlast
#: the node's 100-sample window (BRAKE_STATUS every 10 samples: 20 = 200 ms): a delaying link that
#: releases a held burst of old commands sets the bit for ~14 statuses at most (the fault campaign's
#: 30-40 ms spikes stopped a daemon with 2), two hosts set it for as long as both send
FOREIGN_MIN, CONFLICT_MIN = 3, 20
#: sample periods after which the 8-bit counter may have lapped (half its range: the freshness window)
_LAP_PERIODS = 128
_STATE = {0: "BOOT", 1: "OPERATIONAL", 2: "FAULT"}


class NodeMissingError(TimeoutError):
    """A node's heartbeat was not received in time; the message names the node and its ID."""


class FirmwareError(RuntimeError):
    """A node runs a firmware version the host does not support."""


class CommandConflictError(RuntimeError):
    """Another host commands this device (its BRAKE_CMD frames, or the node's conflict report)."""


@dataclass
class NodeInfo:
    name: str
    can_id: int
    seen: bool = False
    state: int | None = None
    fw: tuple[int, int, int] | None = None
    rejected: int = 0
    heartbeats: int = 0
    reboots: int = 0
    last_seen: float = 0.0  # time.monotonic()
    fw_claim: tuple[int, int, int] | None = None  # an incompatible firmware heard after identification
    fw_claims: int = 0  # ... in that many heartbeats in a row

    def describe(self) -> str:
        if not self.seen:
            return f"{self.name} node (heartbeat 0x{self.can_id:03X}): not heard"
        fw = ".".join(map(str, self.fw or ()))
        return (f"{self.name} node (0x{self.can_id:03X}): {_STATE.get(self.state, self.state)}, "
                f"firmware {fw}, rejected {self.rejected}")


class DeviceClient:
    """Host side of one device on ``bus`` (any ``can.BusABC``)."""

    def __init__(self, bus: can.BusABC, ids: NodeIds | None = None, *, encoder_bits: int = 14,
                 firmware: Iterable[int] = (0, 1, 0), zero_repeats: int = 3, owns_bus: bool = False,
                 period: float = 1e-3, linger: float = 0.05, offsets: Vec3 = ZERO3,
                 clock: Callable[[], int] | None = None) -> None:
        if isinstance(encoder_bits, bool) or not isinstance(encoder_bits, int) or not 1 <= encoder_bits <= 16:
            raise ValueError(f"encoder resolution must be 1..16 bits/rev (the wire's), got {encoder_bits!r}")
        self.encoder_bits = encoder_bits
        if len(offsets) != 3:
            raise ValueError(f"encoder offsets: expected 3 angles [rad], got {offsets!r}")
        self.offsets: Vec3 = (float(offsets[0]), float(offsets[1]), float(offsets[2]))
        self._offset = any(self.offsets)
        self._clock = clock  # None: time.perf_counter_ns, looked up per frame
        self.bus = bus
        self.ids = ids = ids or NodeIds()
        self.firmware = tuple(int(v) for v in firmware)
        if len(self.firmware) != 3:
            raise ValueError(f"firmware version must be (major, minor, patch), got {firmware!r}")
        self.zero_repeats = max(1, int(zero_repeats))
        self.linger = max(0.0, float(linger))
        self.owns_bus = owns_bus
        self.nodes = {"encoder": NodeInfo("encoder", ids.heartbeat_encoder),
                      "brake": NodeInfo("brake", ids.heartbeat_brake)}
        # latest encoder sample
        self.theta: Vec3 = ZERO3
        self.counter: int | None = None
        self.status = 0
        self.k = -1
        self.delta = 0
        self.arrival_ns = 0
        self._booting = False
        self._resync = False
        self._period_ns = int(round(period * 1e9))
        # the device's schedule as the host sees it: the earliest time each sample could have
        # arrived (a lower envelope of the arrivals along the sample grid), for the backlog rule
        self._due_ns = 0
        #: [s] before the next sample is due, stop blocking and poll the bus (0: always block)
        self.spin = 0.0
        # other frames
        self.brake_status: BrakeStatus | None = None
        self.truth: tuple[Vec3, int] | None = None
        self.on_truth: Callable[[Vec3, int], None] | None = None
        # counters
        self.frames_rx = self.encoder_frames = self.stale_frames = self.bad_frames = 0
        self.truth_frames = self.reboots = self.resyncs = self.superseded = self.glitches = 0
        self.commands_sent = self.bad_commands = self.send_errors = 0
        self.foreign_commands = self.conflict_reports = 0
        self._conflict_run = 0  # consecutive BRAKE_STATUS frames with FAULT_CONFLICT
        self.foreign_counters: list[int] = []  # the last few counters of another sender's BRAKE_CMD
        #: True: close() sends nothing (the device is another host's; this client never commanded it)
        self.silent = False
        # hot path: one reusable message, the IDs as locals
        self._cmd = can.Message(arbitration_id=ids.brake_cmd, is_extended_id=False, data=bytearray(8))
        self._cmd_counter = 0
        self._enc_id, self._truth_id, self._status_id = ids.encoder, ids.truth, ids.brake_status
        self._cmd_id = ids.brake_cmd
        self._hb = {ids.heartbeat_encoder: self.nodes["encoder"], ids.heartbeat_brake: self.nodes["brake"]}
        self._send_error_logged = False
        self.closed = False

    # ------------------------------------------------------------------ receiving
    def handle(self, msg: can.Message) -> bool:
        """Process one received frame; True if it was a fresh encoder sample."""
        self.frames_rx += 1
        aid = msg.arbitration_id
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return False
        if aid == self._enc_id:
            return self._encoder(msg.data)
        try:
            if aid == self._truth_id:
                force, counter = decode_truth(msg.data)
                self.truth = (force, counter)
                self.truth_frames += 1
                if self.on_truth is not None:
                    self.on_truth(force, counter)
            elif aid == self._status_id:
                self.brake_status = st = decode_brake_status(msg.data)
                # a status has no checksum: only a well-formed one (a defined watchdog state, defined
                # fault bits) that also says frames were rejected counts as a conflict report
                report = (st.watchdog <= 2 and st.faults < 16 and st.faults & FAULT_CONFLICT
                          and st.faults & FAULT_REJECTED)
                self._conflict_run = self._conflict_run + 1 if report else 0
                self.conflict_reports = max(self.conflict_reports, self._conflict_run)
            elif aid == self._cmd_id:
                self._foreign(msg.data)
            elif aid in self._hb:
                self._heartbeat(self._hb[aid], msg.data)
        except FrameError:
            self.bad_frames += 1
        return False

    def _foreign(self, data: bytearray) -> None:
        """A BRAKE_CMD frame this client did not send: another host commands this device (if it is a
        valid command; FrameError else, counted as a bad frame)."""
        cmd = decode_brake_cmd(bytes(data))
        self.foreign_commands += 1
        self.foreign_counters = [*self.foreign_counters[-7:], cmd.counter]

    @property
    def conflict(self) -> bool:
        """Evidence that another host commands this device (module docstring)."""
        return self.foreign_commands >= FOREIGN_MIN or self.conflict_reports >= CONFLICT_MIN

    def describe_conflict(self) -> str:
        """One line on the other sender (for the daemon's refusal or stop)."""
        ids = self.ids
        parts = []
        if self.foreign_commands:
            ctr = ", ".join(map(str, self.foreign_counters)) or "none readable"
            parts.append(f"{self.foreign_commands} BRAKE_CMD frame(s) on ID 0x{ids.brake_cmd:03X} that this "
                         f"host did not send (their counters: {ctr})")
        if self.conflict_reports:
            parts.append(f"the brake node reports a command conflict in {self.conflict_reports} BRAKE_STATUS "
                         f"frames in a row (0x{ids.brake_status:03X}, FAULT_CONFLICT)")
        return (f"another host is commanding the device at node base 0x{ids.base:03X}: "
                + "; ".join(parts or ["no evidence"]))

    def _encoder(self, data: bytearray) -> bool:
        try:
            counts, counter, status = decode_encoder(data)
        except FrameError:
            self.bad_frames += 1
            return False
        self.encoder_frames += 1
        booting = bool(status & ENC_STATUS_REBOOT)
        last = self.counter
        now = time.perf_counter_ns() if self._clock is None else self._clock()
        if last is None or self._resync or (booting and not self._booting):
            # first sample, after a long gap (the 8-bit counter may have lapped) or a node restart:
            # the counter cannot tell how far the device went on, the clock can
            if last is None:
                self.k = -1
                advance = 1
            else:
                restarted = booting and not self._booting
                if not restarted and not counter_is_fresh(last, counter) \
                        and now - self.arrival_ns < _LAP_PERIODS * self._period_ns:
                    # behind the last accepted sample, and too soon for the counter to have lapped:
                    # an old frame (delayed, duplicated) arriving first after a gap is no news —
                    # taking it would control on stale angles and lose the time
                    self.stale_frames += 1
                    return False
                self.resyncs += 1
                if restarted:
                    log.warning("encoder node restarted (counter %d -> %d): resynchronising", last, counter)
                if not restarted and counter_is_fresh(last, counter):
                    advance = (counter - last) & 0xFF  # a gap the counter still spans
                else:
                    advance = max(1, round((now - self.arrival_ns) / self._period_ns))
            self._resync = False
            delta = 0
        elif counter_is_fresh(last, counter):
            delta = advance = (counter - last) & 0xFF
        else:
            self.stale_frames += 1
            return False
        self._booting = booting
        self.arrival_ns = now
        self._due_ns = now if delta == 0 else min(now, self._due_ns + advance * self._period_ns)
        if status & ENC_STATUS_GLITCH and last is not None:
            self.glitches += 1  # the node flags this reading as bad: hold the last good angles
        else:
            th = decode_angles(counts, self.encoder_bits)
            if self._offset:
                o = self.offsets
                th = (th[0] - o[0], th[1] - o[1], th[2] - o[2])
            self.theta = th
        self.counter = counter
        self.status = status
        self.delta = delta
        self.k += advance
        return True

    @property
    def step(self) -> int:
        """Old name of :attr:`delta` (kept for users' code)."""
        return self.delta

    def resync(self) -> None:
        """Accept the next encoder sample whatever its counter (call after a long gap) — except
        one behind the last accepted sample less than 128 periods after it (an old frame)."""
        self._resync = True

    def _heartbeat(self, node: NodeInfo, data: bytearray) -> None:
        hb = decode_heartbeat(data)
        if node.fw is not None and not self._compatible(hb.fw):
            node.fw_claims = node.fw_claims + 1 if hb.fw == node.fw_claim else 1
            node.fw_claim = hb.fw
            if node.fw_claims < FW_CONFIRM:
                self.bad_frames += 1
                return
        else:
            node.fw_claims = 0
        if node.seen and hb.state == NODE_BOOT and node.state != NODE_BOOT:
            node.reboots += 1
            self.reboots += 1
            log.warning("%s node rebooted (heartbeat BOOT after %s)", node.name,
                        _STATE.get(node.state, node.state))
        node.seen = True
        node.state, node.fw, node.rejected = hb.state, hb.fw, hb.rejected
        node.heartbeats += 1
        node.last_seen = time.monotonic()
        self._check_firmware(node)

    def _compatible(self, fw: tuple[int, int, int]) -> bool:
        want = self.firmware
        return fw[0] == want[0] and fw[1:] >= want[1:]

    def _check_firmware(self, node: NodeInfo) -> None:
        want, fw = self.firmware, node.fw
        assert fw is not None
        if not self._compatible(fw):
            raise FirmwareError(
                f"{node.name} node (0x{node.can_id:03X}) runs firmware {'.'.join(map(str, fw))}; "
                f"this host needs {want[0]}.x ≥ {'.'.join(map(str, want))}")

    def poll(self, timeout: float = 0.0) -> bool:
        """Receive and process at most one frame; True if it was a fresh encoder sample."""
        msg = self.bus.recv(timeout=timeout)
        return False if msg is None else self.handle(msg)

    def wait_encoder(self, timeout: float, latest: bool = True) -> bool:
        """Process frames until a fresh encoder sample arrives (True) or ``timeout`` s pass (False).

        ``latest``: when the host may have fallen behind, also take every frame already waiting,
        so a backlog collapses to its newest sample — acting on old samples would send commands
        for the past. The older samples count as ``superseded`` (and, by the counter, as missed).
        "May have": not the next sample (counter step ≠ 1), or it arrived more than half a period
        after the device's schedule says it could have (the lower envelope of the arrivals along
        the sample grid: a host that is steadily slow drifts off it within a few cycles), or less
        than half a period after the previous sample (the device cannot send that fast: the
        samples are a backlog trickling in — e.g. from a hub that buffered them while the host
        started — whose start the schedule took for on time; in lockstep, where the device
        answers each command at once, that drain runs every cycle, finds no newer sample and
        only takes this sample's TRUTH and status before the command).
        Otherwise no newer sample can be queued yet, and the frames behind this one (its TRUTH,
        the brake node's status) wait until after the cycle's command has left instead of
        delaying it. A drain that finds no newer sample re-anchors the schedule (the device's
        clock may run slower than the nominal period)."""
        recv, handle, pc = self.bus.recv, self.handle, time.perf_counter
        k0 = self.k
        prev_ns = self.arrival_ns
        end = pc() + timeout
        left = timeout
        spin = self.spin
        while True:
            if spin > 0.0 and self.arrival_ns:
                # block only until shortly before the next sample is due, then poll: a thread
                # woken from a blocking wait runs late and cold on these VMs (hybrid wait)
                block = min(left, (self.arrival_ns + self._period_ns) * 1e-9 - spin - pc())
                msg = recv(block) if block > 0.0 else None
                while msg is None and pc() < end:
                    msg = recv(0.0)
            else:
                msg = recv(left if left > 0.0 else 0.0)
            if msg is None:
                return False
            if handle(msg):
                break
            left = end - pc()
            if left <= 0.0:
                return False
        half = self._period_ns // 2
        if latest and (self.delta != 1 or self.arrival_ns - self._due_ns > half
                       or self.arrival_ns - prev_ns < half):
            n, resync = 0, self.delta == 0
            while (msg := recv(0.0)) is not None:
                if handle(msg):
                    n += 1
                    resync |= self.delta == 0
            if n:
                self.superseded += n
                self.delta = 0 if resync else self.k - k0  # the advance over the whole backlog
            else:
                self._due_ns = self.arrival_ns  # not behind after all: this is the schedule now
        return True

    def wait_for_nodes(self, timeout: float = 2.0, nodes: Iterable[str] = NODES) -> dict[str, NodeInfo]:
        """Block until every named node's heartbeat was heard (firmware checked on each)."""
        want = tuple(nodes)
        for n in want:
            if n not in self.nodes:
                raise ValueError(f"unknown node {n!r}: expected one of {', '.join(NODES)}")
        end = time.monotonic() + timeout
        while not all(self.nodes[n].seen for n in want):
            left = end - time.monotonic()
            if left <= 0:
                self.raise_missing(want, timeout)
            self.poll(min(left, 0.05))
        return {n: self.nodes[n] for n in want}

    def missing(self, nodes: Iterable[str] = NODES) -> list[str]:
        return [n for n in nodes if not self.nodes[n].seen]

    def raise_missing(self, nodes: Iterable[str], timeout: float) -> None:
        gone = self.missing(nodes)
        if not gone:
            return
        first = self.nodes[gone[0]]
        where = getattr(self.bus, "channel_info", "") or str(self.bus)
        others = "; ".join(self.nodes[n].describe() for n in NODES if n != gone[0])
        raise NodeMissingError(
            f"no heartbeat from the {first.name} node (CAN ID 0x{first.can_id:03X}) within {timeout:g} s "
            f"on {where} (node base 0x{self.ids.base:03X}); {others}. Is the device powered, on this "
            "bus and at this node base?")

    # ------------------------------------------------------------------ sending
    def send_brake(self, currents: Vec3) -> bool:
        """Send one BRAKE_CMD (next counter, CRC); False if the bus refused it."""
        c = self._cmd_counter
        try:
            payload = encode_brake_cmd(BrakeCommand(currents, c))
        except FrameError as err:
            self.bad_commands += 1
            log.error("brake command %r cannot be encoded (%s): sending zero current", currents, err)
            payload = encode_brake_cmd(BrakeCommand(ZERO3, c))
        msg = self._cmd
        msg.data[:] = payload
        self._cmd_counter = (c + 1) & 0xFF
        try:
            self.bus.send(msg)
        except can.CanError as err:
            self.send_errors += 1
            if not self._send_error_logged:
                log.error("BRAKE_CMD send failed (%s); further failures are counted silently", err)
                self._send_error_logged = True
            return False
        self.commands_sent += 1
        return True

    def zero_brakes(self, repeat: int = 1) -> bool:
        ok = True
        for _ in range(max(1, repeat)):
            ok &= self.send_brake(ZERO3)
        return ok

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        """Brakes to zero current (always), then shut the bus down if this client owns it.

        After the zero commands the client keeps reading for ``linger`` s before the shutdown:
        closing a TCP socket (socketcand) with unread frames in it sends a RST, which can make the
        hub drop the zero commands still in its receive queue."""
        if self.closed:
            return
        self.closed = True
        try:
            if self.silent:  # another host's device: a zero command now would disturb its control
                return
            self.zero_brakes(self.zero_repeats)
            end = time.monotonic() + self.linger
            while (left := end - time.monotonic()) > 0:
                msg = self.bus.recv(left)
                if msg is not None:
                    self.handle(msg)
        finally:
            if self.owns_bus:
                self.bus.shutdown()

    def __enter__(self) -> DeviceClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def counters(self) -> dict:
        return {"frames_rx": self.frames_rx, "encoder_frames": self.encoder_frames,
                "stale_frames": self.stale_frames, "bad_frames": self.bad_frames,
                "truth_frames": self.truth_frames, "reboots": self.reboots, "resyncs": self.resyncs,
                "superseded": self.superseded, "glitches": self.glitches,
                "commands_sent": self.commands_sent, "bad_commands": self.bad_commands,
                "send_errors": self.send_errors, "foreign_commands": self.foreign_commands,
                "conflict_reports": self.conflict_reports}
