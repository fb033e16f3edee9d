"""Telemetry: a preallocated ring buffer the loop writes, drained to disk by another thread.

The loop's cost per cycle is one ``struct.pack_into`` of a fixed row of float64s into the ring's
numpy buffer (no allocation, no I/O). Row ``i`` becomes visible to the reader only when row
``i + 1`` is written (or at :meth:`TelemetryRing.commit`), so the loop may still :meth:`patch` the
newest row — the TRUTH frame of a sample arrives after the command has gone out.

:class:`TelemetryWriter` (a thread) wakes every ``every`` seconds, copies the new rows out and
appends them raw (float64, ``ndarray.tofile``: tens of µs, so the writer holds the GIL only
briefly) to ``PATH.part``; at close that file becomes ``.npz`` (one array per quantity: ``t``,
``theta`` (n, 3), ...) or ``.csv`` (header + rows). Text formatting during the run would hold the
GIL for milliseconds per drain and delay the loop. After a crash ``PATH.part`` holds every row
drained so far: ``np.fromfile(part).reshape(-1, len(columns()))``. With no path it keeps the
newest ``keep`` rows in memory (:meth:`TelemetryWriter.arrays`), for the in-process API and tests:
a window preallocated (and touched) at start, so a daemon that runs for days holds a constant
amount of memory; older rows are counted (``forgotten``). If the writer falls more than a ring
behind, the oldest rows are lost and counted (``dropped``), never the loop blocked. The thread can
also run a periodic callback (the daemon's status line).
"""

from __future__ import annotations

import os
import struct
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

#: (name, width) of each quantity in a row, in order
FIELDS: tuple[tuple[str, int], ...] = (
    ("t", 1), ("k", 1), ("counter", 1), ("flags", 1),
    ("theta", 3), ("theta_dot", 3), ("x", 3), ("xdot", 3), ("F_hat", 3), ("F_d", 3), ("tau_cmd", 3),
    ("F_rendered", 3), ("current", 3), ("F_true", 3), ("compute_us", 1), ("period_us", 1),
    # how sure the estimator is (``auto``; NaN from one that does not say): the std of each F̂
    # component [N], and the joints the still-joint guard took as held (1/0; NaN: no guard)
    ("F_hat_std", 3), ("held", 3),
)
#: ``flags`` column bits: the node was booting; the loop state was (re)initialised at this sample;
#: the ControlStep failed at this sample (zero current was sent); the node flagged the reading as a
#: glitch (the last good angles were used); an app's set_force was older than its stale limit (zero
#: desired force was rendered instead)
FLAG_BOOT, FLAG_RESYNC, FLAG_ERROR, FLAG_GLITCH, FLAG_APP_STALE = 1, 2, 4, 8, 16
FORMATS = (".npz", ".csv")
#: rows kept in memory without a telemetry path: 60 s at 1 kHz (60000 × 40 float64 ≈ 19 MB)
KEEP_ROWS = 60_000


def columns(fields: Sequence[tuple[str, int]] = FIELDS) -> list[str]:
    """Flat column names: ``theta_0``, ``theta_1``, ... for vectors."""
    out = []
    for name, w in fields:
        out.extend([name] if w == 1 else [f"{name}_{i}" for i in range(w)])
    return out


def offsets(fields: Sequence[tuple[str, int]] = FIELDS) -> dict[str, int]:
    """Column index where each quantity starts."""
    out, i = {}, 0
    for name, w in fields:
        out[name] = i
        i += w
    return out


def split(rows: np.ndarray, fields: Sequence[tuple[str, int]] = FIELDS) -> dict[str, np.ndarray]:
    """(n, W) rows -> one array per quantity ((n,) or (n, width))."""
    out, i = {}, 0
    for name, w in fields:
        out[name] = rows[:, i] if w == 1 else rows[:, i:i + w]
        i += w
    return out


class TelemetryRing:
    """Fixed-capacity ring of float64 rows; one writer (the loop), one reader (the writer thread)."""

    def __init__(self, capacity: int = 16384, fields: Sequence[tuple[str, int]] = FIELDS,
                 buffer=None) -> None:
        if capacity < 2:
            raise ValueError(f"telemetry capacity must be ≥ 2 rows, got {capacity!r}")
        self.fields = tuple(fields)
        self.width = sum(w for _, w in self.fields)
        self.capacity = int(capacity)
        if buffer is None:
            self.buf = np.full((self.capacity, self.width), np.nan)
        else:  # e.g. shared memory another process reads (driver/app/shared.py)
            self.buf = np.ndarray((self.capacity, self.width), dtype=np.float64, buffer=buffer)
            self.buf[:] = np.nan
        self._mem = memoryview(self.buf).cast("B")
        self._row = struct.Struct(f"<{self.width}d")
        self._stride = 8 * self.width
        self.head = 0  # rows written so far (the next row's number)
        self.committed = 0  # rows visible to the reader
        self.started = 0  # rows whose write has begun

    def write(self, *values: float) -> int:
        """Append one row (exactly ``width`` numbers); returns its row number."""
        n = self.head
        self.started = n + 1  # before the slot changes: a reader's copy checks it (``read``)
        self._row.pack_into(self._mem, (n % self.capacity) * self._stride, *values)
        self.committed = n  # the previous row is final now
        self.head = n + 1
        return n

    def patch(self, row: int, col: int, *values: float) -> bool:
        """Overwrite columns ``col..`` of a row not yet committed; False if it is too late."""
        if row < self.committed or row >= self.head:
            return False
        base = (row % self.capacity) * self._stride + 8 * col
        struct.pack_into(f"<{len(values)}d", self._mem, base, *values)
        return True

    def commit(self) -> None:
        """Make every written row visible (at the end of a run)."""
        self.committed = self.head

    def read(self, start: int) -> tuple[np.ndarray, int, int]:
        """Rows ``start..committed`` as a copy; returns (rows, next start, rows lost to overrun)."""
        end = self.committed
        lost = 0
        if end - start > self.capacity - 1:  # the loop lapped the reader: the oldest are gone
            lost = end - (self.capacity - 1) - start
            start = end - (self.capacity - 1)
        if end <= start:
            return self.buf[:0].copy(), start, lost
        a, b = start % self.capacity, end % self.capacity
        if a < b:
            rows = self.buf[a:b].copy()
        else:
            rows = np.concatenate([self.buf[a:], self.buf[:b]])
        # the loop may have lapped the copy while it ran (numpy lets go of the GIL for a large
        # copy, and the loop's thread takes it between our bytecodes): row r's slot is rewritten
        # by row r + capacity, whose write may have begun
        first_intact = self.started - self.capacity
        if first_intact > start:
            cut = min(first_intact - start, len(rows))
            rows, lost = rows[cut:], lost + cut
        return rows, end, lost

    def newest(self, n: int = 1) -> tuple[np.ndarray, int]:
        """A copy of the ``n`` newest rows written (oldest first) and the newest row's number (-1:
        none yet), for a reader in another thread (the app endpoint). The newest row may still be
        patched by the loop (its TRUTH frame); each row is read whole, under the GIL, so never
        half-written: ``write`` packs a row in one C call before it advances ``head``."""
        return newest_rows(self.buf, self.head, n)


def newest_rows(buf: np.ndarray, head: int, n: int = 1) -> tuple[np.ndarray, int]:
    """The ``n`` newest of ``head`` rows written into the ring buffer ``buf`` (a copy, oldest first)
    and the newest row's number; see :meth:`TelemetryRing.newest`."""
    cap = len(buf)
    n = min(n, head, cap - 1)
    if n <= 0:
        return buf[:0].copy(), head - 1
    a, b = (head - n) % cap, head % cap
    rows = buf[a:b].copy() if a < b else np.concatenate([buf[a:], buf[:b]])
    return rows, head - 1


def row_writer(ring: TelemetryRing) -> Callable[..., int]:
    """``write_row(t=..., theta=(θ0, θ1, θ2), ...) -> row number``: one argument per quantity of
    ``ring.fields`` (a number, or a sequence of its width), written as one row.

    Generated from the field list (as ``collections.namedtuple`` generates its class), so a row is
    packed by name, in the ring's order, with one ``pack_into`` and no per-cycle flattening."""
    params, flat = [], []
    for name, w in ring.fields:
        if not name.isidentifier():
            raise ValueError(f"telemetry field {name!r} is not an identifier")
        params.append(name)
        flat.extend([name] if w == 1 else [f"{name}[{i}]" for i in range(w)])
    src = f"def write_row({', '.join(params)}):\n    return _write({', '.join(flat)})\n"
    namespace: dict = {"_write": ring.write}
    exec(src, namespace)  # noqa: S102 — the source is built from the field names above, nothing else
    return namespace["write_row"]


class TelemetryWriter:
    """Drains a ring every ``every`` s to ``path`` (.npz/.csv) or to memory (``path=None``)."""

    def __init__(self, ring: TelemetryRing, path: str | os.PathLike | None = None, every: float = 0.1,
                 callback: Callable[[], None] | None = None, callback_every: float = 0.0,
                 keep: int = KEEP_ROWS) -> None:
        self.ring = ring
        self.path = None if path is None else Path(path)
        if self.path is not None and self.path.suffix.lower() not in FORMATS:
            raise ValueError(f"telemetry file {str(self.path)!r}: expected a {' or '.join(FORMATS)} suffix")
        self.every = float(every)
        self.callback = callback
        self.callback_every = float(callback_every)
        self.rows_written = 0
        self.dropped = 0
        if keep < 1:
            raise ValueError(f"telemetry: rows kept in memory must be ≥ 1, got {keep!r}")
        self.keep = int(keep)
        #: the in-memory window (no path): allocated at start(), the newest row at _mem_next - 1
        self._mem: np.ndarray | None = None
        self._mem_next = 0
        self.error: BaseException | None = None
        self._next = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._fh = None
        self._closed = False

    # ------------------------------------------------------------------ life cycle
    @property
    def forgotten(self) -> int:
        """Rows written but no longer in the in-memory window (no path)."""
        return 0 if self.path is not None else max(0, self.rows_written - self.keep)

    def start(self) -> TelemetryWriter:
        if self.path is None:
            self._mem = np.full((self.keep, self.ring.width), np.nan)  # touched now: RSS stays put
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self._part, "wb")  # noqa: SIM115 (closed in close())
        self._thread = threading.Thread(target=self._run, name="telemetry-writer", daemon=True)
        self._thread.start()
        return self

    @property
    def _part(self) -> Path:
        assert self.path is not None
        return self.path.with_name(self.path.name + ".part")

    def close(self) -> None:
        """Stop the thread, write every committed row, finish the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.ring.commit()
        self.drain()
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            self._finish()

    def __enter__(self) -> TelemetryWriter:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ work
    def _run(self) -> None:
        next_cb = time.monotonic() + self.callback_every
        try:
            while not self._stop.wait(self.every):
                self.drain()
                if self.callback is not None and self.callback_every > 0 and time.monotonic() >= next_cb:
                    next_cb += self.callback_every
                    self.callback()
        except BaseException as err:  # keep the loop alive; the daemon reports it at exit
            self.error = err

    def drain(self) -> int:
        """Move the new committed rows out of the ring; returns how many."""
        with self._lock:
            rows, self._next, lost = self.ring.read(self._next)
            self.dropped += lost
            if len(rows) == 0:
                return 0
            if self._fh is None:
                self._remember(rows)
            else:
                rows.tofile(self._fh)
                self._fh.flush()
            self.rows_written += len(rows)
            return len(rows)

    def _remember(self, rows: np.ndarray) -> None:
        if self._mem is None:  # drained without start(): allocate now
            self._mem = np.full((self.keep, self.ring.width), np.nan)
        rows = rows[-self.keep:]
        a = self._mem_next % self.keep
        first = min(len(rows), self.keep - a)
        self._mem[a:a + first] = rows[:first]
        self._mem[:len(rows) - first] = rows[first:]
        self._mem_next += len(rows)

    def _finish(self) -> None:
        raw = np.fromfile(self._part, dtype=np.float64).reshape(-1, self.ring.width)
        assert self.path is not None
        if self.path.suffix.lower() == ".csv":
            np.savetxt(self.path, raw, delimiter=",", fmt="%.17g", header=",".join(columns(self.ring.fields)),
                       comments="")
        else:
            np.savez(self.path, columns=np.array(columns(self.ring.fields)), **split(raw, self.ring.fields))
        self._part.unlink()

    def arrays(self) -> dict[str, np.ndarray]:
        """The rows kept in memory (``path=None``; the newest ``keep``), oldest first, one array per
        quantity."""
        with self._lock:
            n = min(self.rows_written, self.keep)
            if self._mem is None or n == 0:
                rows = np.zeros((0, self.ring.width))
            else:
                end = self._mem_next % self.keep
                idx = (np.arange(end - n, end)) % self.keep
                rows = self._mem[idx]
        return split(rows, self.ring.fields)


def load(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a telemetry file (.npz or .csv) back as one array per quantity."""
    p = Path(path)
    if p.suffix.lower() == ".npz":
        with np.load(p) as z:
            return {k: z[k] for k in z.files if k != "columns"}
    rows = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    return split(rows)
