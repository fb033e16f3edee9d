"""The daemon's loop allocates nothing that grows: over 10 000 cycles (lockstep against the emulator
in another process, through a private hub), tracemalloc finds no line of the host's code (driver/,
estimator/) holding more memory at the end than after the warm-up — neither the telemetry (a
fixed window without a path) nor any per-cycle structure. The emulator runs elsewhere so that
its own records (it keeps its truth) are not counted as the loop's."""

from __future__ import annotations

import threading
import time
import tracemalloc
from pathlib import Path

from driver.daemon import Daemon
from tools.hil.daemon_run import daemon_config
from tools.hil.device import HilDevice, HilOptions

ROOT = Path(__file__).resolve().parents[1]
HOST_CODE = (str(ROOT / "driver"), str(ROOT / "estimator"))
WARM, CYCLES = 2000, 10_000
#: bytes a line may hold more at the end than after the warm-up: objects in flight in the cycle
#: that is running when the snapshot is taken, not a leak (a leak of one float a cycle is 240 kB)
SLACK = 16 << 10


def _host_lines(snapshot: tracemalloc.Snapshot) -> dict[tuple[str, int], int]:
    """Bytes held per line of host code."""
    out: dict[tuple[str, int], int] = {}
    for stat in snapshot.statistics("lineno"):
        frame = stat.traceback[0]
        if frame.filename.startswith(HOST_CODE):
            out[(frame.filename, frame.lineno)] = stat.size
    return out


def test_ten_thousand_daemon_cycles_allocate_nothing_that_grows():
    # S2: free motion, the hand moving all the time; the emulator is `haptics sim` in another process
    dev = HilDevice(HilOptions(interface="hub"), 2, client=False)
    scn = dev.scenario.with_(duration=(WARM + CYCLES + 200) * dev.scenario.dt)
    dev.scenario = scn
    # spin 0: the loop blocks in recv instead of polling before each sample (in lockstep the device
    # answers late, and every poll's objects are traced: 10 000 polling cycles took ~8 min)
    cfg = daemon_config(scn, "jkf_rate", config={"loop": {"spin": 0.0}})
    snaps: list[tracemalloc.Snapshot] = []
    tracemalloc.start(1)
    try:
        dev.open()
        daemon = Daemon(dev.host_bus, cfg, status=None)  # no telemetry path: the in-memory window
        dev.start()

        def watch() -> None:
            for mark in (WARM, WARM + CYCLES):
                while daemon.cycles < mark and not daemon.stopping:
                    time.sleep(0.005)
                snaps.append(tracemalloc.take_snapshot())

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        summary = daemon.run(n_cycles=WARM + CYCLES + 100)
        watcher.join(30)
    finally:
        dev.close()
        tracemalloc.stop()
    assert summary["cycles"] == WARM + CYCLES + 100 and summary["step_errors"] == 0
    assert len(snaps) == 2
    before, after = _host_lines(snaps[0]), _host_lines(snaps[1])
    grown = {f"{Path(f).relative_to(ROOT)}:{n}": after[(f, n)] - before.get((f, n), 0)
             for f, n in after if after[(f, n)] - before.get((f, n), 0) > SLACK}
    assert grown == {}


def test_the_check_sees_host_code_that_keeps_what_it_allocates():
    """The comparison above, on a leak made on purpose in host code (rings kept alive)."""
    from driver.telemetry import TelemetryRing

    kept = []
    tracemalloc.start(1)
    try:
        before = _host_lines(tracemalloc.take_snapshot())
        kept.extend(TelemetryRing(64) for _ in range(200))  # ~200 × 64 × 30 × 8 B in driver/telemetry.py
        after = _host_lines(tracemalloc.take_snapshot())
    finally:
        tracemalloc.stop()
    grown = [k for k in after if after[k] - before.get(k, 0) > SLACK]
    assert any(Path(f).name == "telemetry.py" for f, _ in grown), grown
