"""The shared memory between the 1 kHz loop and the app endpoint's own process.

One block (``multiprocessing.shared_memory``), made by the daemon's process::

    int64 header   HEAD rows written · DUE sample at which the endpoint wants a wake-up ·
                   APPLIED seq of the intent the loop acts on · SLOT seqlock counter ·
                   SEQ, KIND, SCENE_ID, STAMP_NS, STALE_NS of the newest intent
    float64        FORCE (3) of the newest intent [N]
    float64 ring   the telemetry rows (driver/telemetry.py), written by the loop

The mailbox is a single slot with a seqlock: its one writer (the endpoint) makes the counter odd,
writes the intent, makes it even; the loop reads the counter once per cycle and, only when it
changed, the intent and the counter again: a torn read (the writer was mid-way) is ignored and
read again next cycle. Neither side ever waits for the other, and no lock is shared: the endpoint
is another process, so it cannot hold the loop's GIL. A scene's ControlStep is built in the daemon's
process beforehand (driver/app/bridge.py) and named in the slot by its id.
"""

from __future__ import annotations

import os
from multiprocessing import shared_memory

import numpy as np

from driver.telemetry import FIELDS, TelemetryRing

from .mailbox import DEFAULT_STALE_LIMIT, FORCE, KINDS, RELEASE, SCENE, Intent

HEAD, DUE, APPLIED, SLOT, SEQ, KIND, SCENE_ID, STAMP_NS, STALE_NS = range(9)
N_INT, N_FLOAT = 16, 4
_RING_AT = 8 * (N_INT + N_FLOAT)
NEVER = 1 << 62


def block_size(capacity: int, width: int) -> int:
    return _RING_AT + 8 * capacity * width


class Block:
    """The shared block's views; ``Block.create(...)`` (daemon) or ``Block.attach(name, ...)``."""

    def __init__(self, shm: shared_memory.SharedMemory, capacity: int, width: int, owner: bool) -> None:
        self.shm, self.capacity, self.width, self.owner = shm, capacity, width, owner
        # memoryviews, not numpy: an item is a plain int/float in ~50 ns (a numpy scalar costs 4x)
        self.ints = shm.buf[:8 * N_INT].cast("q")
        self.floats = shm.buf[8 * N_INT:_RING_AT].cast("d")

    @classmethod
    def create(cls, capacity: int, width: int) -> Block:
        shm = shared_memory.SharedMemory(create=True, size=block_size(capacity, width))
        b = cls(shm, capacity, width, owner=True)
        for i in range(N_INT):
            b.ints[i] = 0
        b.ints[DUE] = NEVER
        for i in range(N_FLOAT):
            b.floats[i] = 0.0
        return b

    @classmethod
    def attach(cls, name: str, capacity: int, width: int) -> Block:
        shm = shared_memory.SharedMemory(name=name, track=False) if _TRACK_KW else _attach_untracked(name)
        return cls(shm, capacity, width, owner=False)

    def ring_buffer(self) -> memoryview:
        return self.shm.buf[_RING_AT:block_size(self.capacity, self.width)]

    def ring_rows(self) -> np.ndarray:
        return np.ndarray((self.capacity, self.width), dtype=np.float64, buffer=self.shm.buf, offset=_RING_AT)

    def close(self) -> None:
        for v in (self.ints, self.floats):  # the views first, then the mapping
            v.release()
        try:
            self.shm.close()
        except BufferError:
            # a view still alive somewhere (a telemetry array handed out): the mapping goes when the
            # last view does; drop our handle so SharedMemory.__del__ does not retry (and print) at exit
            self.shm._mmap = None  # type: ignore[attr-defined]
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


_TRACK_KW = "track" in shared_memory.SharedMemory.__init__.__code__.co_varnames


def _attach_untracked(name: str) -> shared_memory.SharedMemory:
    """Python < 3.13 registers an attached block with the resource tracker, which would unlink the
    daemon's block when THIS process exits: unregister it again."""
    from multiprocessing import resource_tracker

    shm = shared_memory.SharedMemory(name=name)
    try:
        resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001 — an older tracker: nothing was registered
        pass
    return shm


class AppPort:
    """The loop's end (daemon process): the ring it writes, the slot it reads, the wake-up it sends."""

    def __init__(self, capacity: int = 16384, fields=FIELDS) -> None:
        width = sum(w for _, w in fields)
        self.block = Block.create(capacity, width)
        self.ring = TelemetryRing(capacity, fields, buffer=self.block.ring_buffer())
        self.ints = self.block.ints  # the loop reads DUE and SLOT, writes HEAD and APPLIED
        self._floats = self.block.floats
        self.steps: dict[int, object] = {}  # scene id -> its ControlStep (driver/app/bridge.py)
        self.scenes: dict[int, dict] = {}  # scene id -> the scene it renders (for status and tests)
        self.app_step: object = None  # the force/release step (set by the daemon)
        self.read_fd, self.write_fd = os.pipe()  # the wake-up: a byte per due state
        os.set_blocking(self.write_fd, False)
        self._last = 0

    def poll(self) -> Intent | None:
        """A new, whole intent from the slot, or None (nothing new, or torn: next cycle)."""
        ints = self.ints
        s = ints[SLOT]
        if s == self._last or s & 1:
            return None
        seq, kind, sid, stamp, stale = ints[SEQ], ints[KIND], ints[SCENE_ID], ints[STAMP_NS], ints[STALE_NS]
        f = self._floats
        force = (f[0], f[1], f[2])
        if ints[SLOT] != s:
            return None
        self._last = s
        k = KINDS[kind]
        step = self.steps.get(sid) if k == SCENE else self.app_step
        if step is None:  # a scene id the bridge never built: refuse it, keep the current intent
            return None
        return Intent(seq, k, step, force, stamp, stale,
                      self.scenes.get(sid, {}) if k == SCENE else {"type": "none"})

    def notify(self) -> None:
        """Wake the endpoint (a state is due); never blocks, a full pipe already wakes it."""
        try:
            os.write(self.write_fd, b"\0")
        except (BlockingIOError, OSError):
            pass

    def close(self) -> None:
        for fd in (self.read_fd, self.write_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        self.ring.buf = np.zeros((1, self.ring.width))  # drop the views before the mapping goes
        self.ring._mem = memoryview(self.ring.buf).cast("B")
        self.block.close()


class SlotWriter:
    """The endpoint's end of the slot (the one writer)."""

    def __init__(self, block: Block) -> None:
        self.ints, self.floats = block.ints, block.floats
        self.seq = 0

    def post(self, kind: str, force=(0.0, 0.0, 0.0), stale_limit: float = DEFAULT_STALE_LIMIT,
             scene_id: int = 0, stamp_ns: int = 0) -> int:
        """Publish one intent; returns its seq (the loop reports it back in APPLIED)."""
        ints, f = self.ints, self.floats
        self.seq += 1
        s = ints[SLOT]
        ints[SLOT] = s + 1  # odd: being written
        ints[SEQ], ints[KIND], ints[SCENE_ID] = self.seq, KINDS.index(kind), int(scene_id)
        ints[STAMP_NS], ints[STALE_NS] = int(stamp_ns), int(round(stale_limit * 1e9))
        f[0], f[1], f[2] = (float(v) for v in force)
        ints[SLOT] = s + 2  # even: whole
        return self.seq


__all__ = ["APPLIED", "AppPort", "Block", "DUE", "FORCE", "HEAD", "NEVER", "RELEASE", "SCENE", "SlotWriter"]
