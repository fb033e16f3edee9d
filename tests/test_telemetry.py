"""Telemetry ring + writer thread: every row the loop wrote reaches the file, in order, off-loop."""

from __future__ import annotations

import struct
import threading
import time

import numpy as np
import pytest

from driver.telemetry import FIELDS, TelemetryRing, TelemetryWriter, columns, load, offsets, split

W = sum(w for _, w in FIELDS)


def row(i: int) -> list[float]:
    return [i + 0.001 * j for j in range(W)]


def test_ring_commits_one_row_late_and_patches_only_the_open_row() -> None:
    ring = TelemetryRing(8)
    ring.write(*row(0))
    rows, nxt, lost = ring.read(0)
    assert len(rows) == 0 and nxt == 0 and lost == 0  # row 0 still open (its TRUTH may follow)
    col = offsets()["F_true"]
    assert ring.patch(0, col, 1.0, 2.0, 3.0)
    ring.write(*row(1))
    assert not ring.patch(0, col, 9.0, 9.0, 9.0)  # committed: too late
    rows, nxt, _ = ring.read(0)
    assert nxt == 1
    expect = np.array(row(0))
    expect[col:col + 3] = (1.0, 2.0, 3.0)
    np.testing.assert_array_equal(rows[0], expect)


def test_ring_wraps_and_counts_what_a_slow_reader_lost() -> None:
    ring = TelemetryRing(16)
    got, start = [], 0
    for i in range(40):
        ring.write(*row(i))
        if i % 5 == 4:
            rows, start, lost = ring.read(start)
            assert lost == 0
            got.extend(rows[:, 0])
    ring.commit()
    rows, start, _ = ring.read(start)
    got.extend(rows[:, 0])
    assert got == list(range(40))
    for i in range(40, 100):  # 60 rows without reading: only the last 15 survive
        ring.write(*row(i))
    ring.commit()
    rows, start, lost = ring.read(start)
    assert lost == 60 - 15 and list(rows[:, 0]) == list(range(85, 100))


def test_ring_rejects_a_row_of_the_wrong_width() -> None:
    ring = TelemetryRing(4)
    with pytest.raises(struct.error):  # the layout is fixed
        ring.write(1.0, 2.0)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_writer_thread_streams_every_row_to_the_file(tmp_path, suffix) -> None:
    ring = TelemetryRing(256)  # 20× what the producer writes between two drains
    path = tmp_path / f"tel{suffix}"
    calls = []
    writer = TelemetryWriter(ring, path, every=0.005, callback=lambda: calls.append(1), callback_every=0.02)
    writer.start()
    n = 1000
    for i in range(n):
        ring.write(*row(i))
        if i % 4 == 3:
            time.sleep(0.001)  # a paced producer, like the loop
    writer.close()
    assert writer.dropped == 0 and writer.rows_written == n
    assert calls, "the periodic callback never ran"
    data = load(path)
    assert set(data) == {name for name, _ in FIELDS}
    assert data["theta"].shape == (n, 3)
    full = np.array([row(i) for i in range(n)])
    expect = split(full)
    for name, _ in FIELDS:
        np.testing.assert_allclose(data[name], expect[name], rtol=1e-9)
    if suffix == ".csv":
        assert path.read_text().splitlines()[0].split(",") == columns()
    assert not path.with_name(path.name + ".part").exists()


@pytest.mark.parametrize("every", [0.05, 0.0005])
def test_writer_in_memory_counts_rows_lost_to_a_burst(every: float) -> None:
    # drained often, the copy races the writer: a row rewritten while it was copied must count as
    # lost, never come out as another row (before the fix: 134 of 200 runs at 0.5 ms)
    for _ in range(10):
        ring = TelemetryRing(128)
        writer = TelemetryWriter(ring, None, every=every).start()
        t = threading.Thread(target=lambda r=ring: [r.write(*row(i)) for i in range(5000)])  # no pacing
        t.start()
        t.join()
        writer.close()
        t_rows = writer.arrays()["t"]
        assert writer.rows_written + writer.dropped == 5000  # nothing vanishes uncounted
        assert t_rows[-1] == 4999 and np.all(np.diff(t_rows) > 0)  # in order, the newest kept


def test_writer_refuses_unknown_formats(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"\.npz or \.csv"):
        TelemetryWriter(TelemetryRing(4), tmp_path / "x.json")


def test_part_file_holds_every_drained_row_while_running(tmp_path) -> None:
    ring = TelemetryRing(64)
    path = tmp_path / "tel.csv"
    writer = TelemetryWriter(ring, path, every=3600.0).start()  # drained by hand below
    for i in range(10):
        ring.write(*row(i))
    writer.drain()
    part = np.fromfile(path.with_name("tel.csv.part")).reshape(-1, len(columns()))
    np.testing.assert_array_equal(part, np.array([row(i) for i in range(9)]))  # row 9 still open
    writer.close()
    assert len(load(path)["t"]) == 10


def test_writer_in_memory_keeps_a_bounded_window_of_the_newest_rows() -> None:
    """Without a path the writer holds the newest ``keep`` rows and no more, whatever the run's
    length; each row is exactly the one written (wrap-around included)."""
    ring = TelemetryRing(64)
    writer = TelemetryWriter(ring, None, every=3600.0, keep=100).start()  # drained by hand below
    assert writer._mem is not None
    held = writer._mem.nbytes
    written = 0
    for chunk in (30, 50, 40, 63, 7, 63):  # crosses the window's end several times
        for _ in range(chunk):
            ring.write(*row(written))
            written += 1
        writer.drain()
        assert writer._mem.nbytes == held  # nothing grows
    ring.commit()
    writer.drain()
    writer.close()
    t = writer.arrays()["t"]
    assert writer.rows_written == written == 253 and writer.forgotten == 153
    assert t.tolist() == [float(i) for i in range(153, 253)]  # the newest 100, oldest first
    theta = writer.arrays()["theta"]
    np.testing.assert_array_equal(theta[:, 0], np.array([row(i)[4] for i in range(153, 253)]))


def test_writer_in_memory_short_run_returns_every_row() -> None:
    ring = TelemetryRing(64)
    writer = TelemetryWriter(ring, None, every=3600.0, keep=1000).start()
    for i in range(10):
        ring.write(*row(i))
    writer.close()
    assert writer.arrays()["t"].tolist() == [float(i) for i in range(10)] and writer.forgotten == 0
