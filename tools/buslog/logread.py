"""A recorded bus log → what the host saw, sample by sample (for ``haptics replay`` and ``identify``).

:func:`read_frames` reads any format python-can's ``can.LogReader`` reads (blf, asc, log, csv, ...)
and turns every way a file can be bad into one :class:`LogError` line: not a log, an unknown
format, a BLF shorter than its header says (truncated, or never closed), a parse error (with the
number of frames read before it), no frames at all.

:func:`host_view` decodes the frames of one device (its node base) exactly as the daemon does live:
they go through a :class:`driver.client.DeviceClient` — the same decode (half-count correction, the
device file's offsets), counter logic (a lost frame advances the sample number by the counter, an
old or duplicated one is discarded and counted, a reboot resynchronises), glitch and TRUTH handling
— with the log's timestamps as its clock. The daemon's stale rule is applied to those timestamps
(a gap over ``stale_limit`` and the next sample re-initialises). Every fresh ENCODER sample is one
row; the TRUTH frame of its counter (if the device sent them) is its true force.

BRAKE_CMD frames are checked as the brake node checks them (DLC, CRC, range, counter freshness;
``driver.protocol``). The first one accepted after sample k's ENCODER frame is the host's answer to
k (``answer``); the last one before the next ENCODER frame is what the node applies over
[t_k, t_k+1] (``command``; they differ only where the host sent more than one, e.g. its closing
zero commands). A sample no command answered keeps the
previous setpoint, as the node does, until its watchdog (``watchdog`` samples) zeroes it. Frames are
taken in the order of their timestamps (a recorder with several feeding threads may write them out
of order).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from driver.client import DeviceClient, FirmwareError
from driver.protocol import FrameError, NodeIds, counter_is_fresh, decode_brake_cmd


class LogError(ValueError):
    """A log that cannot be used; the message is one line naming the file and why."""


class _NoBus(can.BusABC):
    """The client's bus in a replay: nothing to receive (frames are handed over), nothing sent."""

    channel_info = "replay"

    def __init__(self) -> None:
        super().__init__(channel="replay")

    def _recv_internal(self, timeout):  # noqa: ANN001 (python-can's signature)
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("a replay sends nothing")


def _blf_check(path: Path) -> None:
    """A BLF states its size in its header when it is closed: shorter means truncated."""
    try:
        r = can.BLFReader(str(path))
    except Exception as err:  # python-can raises BLFParseError, struct.error, ... by what it finds
        raise LogError(f"{path}: not a BLF log ({type(err).__name__}: {err})") from None
    try:
        size = os.path.getsize(path)
        if r.file_size == 0:
            raise LogError(f"{path}: the BLF log was never closed (its header states no size): the "
                           "recorder was stopped before it finished the file")
        if size < r.file_size:
            raise LogError(f"{path}: truncated BLF log: {size} of the {r.file_size} bytes its header states")
    finally:
        r.stop()


def read_frames(path: str | os.PathLike) -> list[can.Message]:
    """Every frame of the log at ``path``, in file order; LogError (one line) if it is not a usable log."""
    p = Path(path)
    if not p.is_file():
        raise LogError(f"{p}: no such file" if not p.exists() else f"{p}: not a file")
    if p.suffix.lower() == ".blf":
        _blf_check(p)
    frames: list[can.Message] = []
    try:
        for msg in can.LogReader(str(p)):
            frames.append(msg)
    except Exception as err:  # format-specific parse errors; none of them is worth a traceback
        what = str(err).splitlines()[0] if str(err) else ""
        raise LogError(f"{p}: cannot read it as a CAN log (after {len(frames)} frames): "
                       f"{type(err).__name__}: {what}") from None
    if not frames:
        raise LogError(f"{p}: holds no CAN frames (not a log, or an empty one)")
    return frames


@dataclass
class HostView:
    """One device's samples as the host decoded them; every array has one row per fresh sample."""

    ids: NodeIds
    dt: float
    k: np.ndarray  # (n,) sample number from the first sample (the client's: lost frames count)
    t_log: np.ndarray  # (n,) the log's timestamp of each ENCODER frame [s]
    counter: np.ndarray  # (n,) the ENCODER counter
    delta: np.ndarray  # (n,) counter advance; 0: first sample or resynchronised
    status: np.ndarray  # (n,) ENC_STATUS bits
    theta: np.ndarray  # (n, 3) decoded joint angles [rad]
    F_true: np.ndarray  # (n, 3) the TRUTH frames' force [N]; NaN where none
    command: np.ndarray  # (n, 3) the currents applied over [t_k, t_k+1] [A] (held, as the node holds)
    answered: np.ndarray  # (n,) a BRAKE_CMD answered this sample
    answer: np.ndarray  # (n, 3) the first command after the sample [A] (0 where none)
    counts: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.k)

    @property
    def t(self) -> np.ndarray:
        """Device time k·dt [s], the daemon's."""
        return self.k * self.dt

    @property
    def has_truth(self) -> bool:
        return bool(np.isfinite(self.F_true).all(axis=1).any())


def host_view(frames: list[can.Message], ids: NodeIds | None = None, *, encoder_bits: int = 14,
              offsets: tuple[float, float, float] = (0.0, 0.0, 0.0), dt: float = 1e-3,
              stale_limit: float = 0.010, watchdog: int = 5, firmware: tuple[int, int, int] = (0, 1, 0),
              source: str = "log") -> HostView:
    """Decode one device's frames (module docstring); LogError if it sent no ENCODER frame."""
    ids = ids or NodeIds()
    now = [0]
    client = DeviceClient(_NoBus(), ids, encoder_bits=encoder_bits, firmware=firmware, period=dt,
                          offsets=offsets, clock=lambda: now[0])
    rows: list[list] = []  # k, t, counter, delta, status, theta, F_true, command, answered, answer
    truth_wait: dict[int, tuple] = {}  # TRUTH frames ahead of their sample, by counter
    by_counter: dict[int, int] = {}  # counter -> latest row with it (for TRUTH after its sample)

    def on_truth(force: tuple[float, float, float], counter: int) -> None:
        row = by_counter.get(counter)
        if row is not None and row >= len(rows) - 2 and np.isnan(rows[row][6][0]):
            rows[row][6] = tuple(force)
        else:
            truth_wait[counter] = tuple(force)

    client.on_truth = on_truth
    cmd = {"accepted": 0, "dlc": 0, "checksum": 0, "range": 0, "stale": 0}
    last_counter: int | None = None
    setpoint, set_at = (0.0, 0.0, 0.0), None  # the node's setpoint, and the row that set it
    mine = range(ids.base, ids.base + 0x10)
    other = 0
    last_fresh_t = None
    stale_resyncs = 0
    bad_fw = None
    # in time order (stable: equal stamps keep the file's order): a recorder fed by several threads
    # (python-can's virtual bus) may write a frame after one sent later
    for msg in sorted(frames, key=lambda m: m.timestamp):
        if msg.is_extended_id or msg.arbitration_id not in mine or msg.is_error_frame:
            other += 1
            continue
        now[0] = int(round(msg.timestamp * 1e9))
        aid = msg.arbitration_id
        if aid == ids.brake_cmd:  # the host's command (the client would count it as another host's)
            try:
                if msg.is_remote_frame:
                    raise FrameError("dlc", "remote frame")
                c = decode_brake_cmd(bytes(msg.data))
            except FrameError as err:
                cmd[err.reason] += 1
                continue
            if not counter_is_fresh(last_counter, c.counter):
                cmd["stale"] += 1
                continue
            cmd["accepted"] += 1
            last_counter = c.counter
            if rows:
                setpoint, set_at = c.currents, len(rows) - 1
                if not rows[-1][8]:
                    rows[-1][8], rows[-1][9] = True, c.currents
                rows[-1][7] = c.currents
            continue
        if aid == ids.encoder and last_fresh_t is not None and msg.timestamp - last_fresh_t > stale_limit:
            client.resync()  # the daemon's stale rule, on the log's clock
            stale_resyncs += 1
        try:
            fresh = client.handle(msg)
        except FirmwareError as err:  # a heartbeat the host would refuse: say so, keep decoding
            bad_fw = str(err)
            continue
        if not fresh:
            continue
        last_fresh_t = msg.timestamp
        if set_at is not None and len(rows) - set_at >= watchdog:
            setpoint, set_at = (0.0, 0.0, 0.0), None  # the node's watchdog
        force = truth_wait.pop(client.counter, (np.nan,) * 3)
        by_counter[client.counter] = len(rows)
        rows.append([client.k, msg.timestamp, client.counter, client.delta, client.status, client.theta,
                     force, setpoint, False, (0.0, 0.0, 0.0)])
    client.bus.shutdown()
    if not rows:
        seen = sorted({m.arbitration_id for m in frames if not m.is_extended_id})
        ids_text = ", ".join(f"0x{i:03X}" for i in seen[:12]) + (" ..." if len(seen) > 12 else "")
        raise LogError(f"{source}: no ENCODER frames (ID 0x{ids.encoder:03X}, node base 0x{ids.base:03X}) "
                       f"among its {len(frames)} frames (IDs seen: {ids_text or 'none'})")
    k = np.array([r[0] for r in rows], dtype=np.int64)
    delta = np.array([r[3] for r in rows], dtype=np.int64)
    cc = client.counters()
    counts = {
        "frames": len(frames), "other_frames": other, "encoder_frames": cc["encoder_frames"],
        "samples": len(rows), "lost_samples": int(np.clip(delta - 1, 0, None).sum()),
        "stale_or_duplicate_encoder_frames": cc["stale_frames"], "resyncs": cc["resyncs"],
        "stale_resyncs": stale_resyncs, "glitches": cc["glitches"], "reboots": cc["reboots"],
        "bad_frames": cc["bad_frames"], "truth_frames": cc["truth_frames"],
        "brake_cmd": dict(cmd), "answered_samples": int(sum(r[8] for r in rows)),
        "heartbeats": {n: i.heartbeats for n, i in client.nodes.items()},
    }
    if bad_fw:
        counts["firmware_refused"] = bad_fw
    return HostView(ids, dt, k, np.array([r[1] for r in rows]), np.array([r[2] for r in rows]), delta,
                    np.array([r[4] for r in rows]), np.array([r[5] for r in rows], dtype=float),
                    np.array([r[6] for r in rows], dtype=float), np.array([r[7] for r in rows], dtype=float),
                    np.array([r[8] for r in rows], dtype=bool), np.array([r[9] for r in rows], dtype=float),
                    counts)
