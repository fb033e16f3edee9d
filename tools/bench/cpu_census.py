"""Who else ran on the CPUs: every other thread's CPU time and runs over a stretch of time.

A 1 kHz loop on a small machine is delayed by whatever else the kernel runs on its CPU: a kernel
thread, a monitoring agent, another process. ``snapshot()`` reads each thread's scheduler counters
(``/proc/PID/task/TID/schedstat``: time on a CPU [ns], times it was scheduled in) and
``others(before, after, ...)`` turns two snapshots into the threads that took the most CPU in
between, leaving out the processes being measured. ``haptics bench loop`` reports it for the
daemon's run as ``"other_threads"``, so a missed target can be traced to a named thread: on the
2-vCPU development VM, a kernel memory-monitoring thread that runs about 1.7 ms every 512 ms, for one.
Linux only: elsewhere (or without schedstat) ``snapshot()`` returns None.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import NamedTuple


class ThreadStat(NamedTuple):
    pid: int  # the process (thread group) id
    tid: int
    comm: str
    run_ns: int  # time spent on a CPU
    slices: int  # times it was scheduled onto a CPU


def snapshot(proc: str = "/proc") -> dict[int, ThreadStat] | None:
    """Every thread's counters now, by tid; None where the kernel does not expose them."""
    try:
        pids = [int(p) for p in os.listdir(proc) if p.isdigit()]
    except OSError:
        return None
    out: dict[int, ThreadStat] = {}
    seen_any = False
    for pid in pids:
        base = f"{proc}/{pid}/task"
        try:
            tids = [int(t) for t in os.listdir(base)]
        except OSError:  # the process ended meanwhile
            continue
        for tid in tids:
            try:
                with open(f"{base}/{tid}/schedstat") as f:
                    fields = f.read().split()
                with open(f"{base}/{tid}/comm") as f:
                    comm = f.read().strip()
            except OSError:
                continue
            seen_any = True
            out[tid] = ThreadStat(pid, tid, comm, int(fields[0]), int(fields[2]))
    return out if seen_any else None


def others(before: dict[int, ThreadStat] | None, after: dict[int, ThreadStat] | None,
           duration: float, exclude_pids: Iterable[int] = (), top: int = 8) -> dict | None:
    """The ``top`` threads by CPU time between two snapshots, outside ``exclude_pids``.

    ``{"cpu_ms_total": ..., "threads": [{"comm", "pid", "tid", "cpu_ms", "runs_per_s",
    "mean_run_us"}, ...]}``: ``runs_per_s`` counts each time the thread was put on a CPU (a wake-up
    or a return after being preempted); a thread born in between counts from zero."""
    if before is None or after is None or not duration > 0:
        return None
    skip = set(exclude_pids)
    rows = []
    total = 0
    for tid, a in after.items():
        if a.pid in skip:
            continue
        b = before.get(tid)
        run = a.run_ns - (b.run_ns if b is not None and b.pid == a.pid else 0)
        n = a.slices - (b.slices if b is not None and b.pid == a.pid else 0)
        if run <= 0:  # a thread that ran all along without being switched out has n == 0
            continue
        total += run
        rows.append((run, n, a))
    rows.sort(key=lambda r: r[0], reverse=True)
    return {
        "cpu_ms_total": round(total / 1e6, 2),
        "threads": [{"comm": a.comm, "pid": a.pid, "tid": a.tid, "cpu_ms": round(run / 1e6, 2),
                     "runs_per_s": round(n / duration, 1), "mean_run_us": round(run / max(n, 1) / 1e3, 1)}
                    for run, n, a in rows[:top]],
    }


def cpu_ticks(proc: str = "/proc") -> dict[str, list[int]] | None:
    """Each CPU's time counters from ``/proc/stat`` (user nice system idle iowait irq softirq steal
    ...) in clock ticks, by CPU name ("cpu0", ...); None where there is no such file."""
    try:
        with open(f"{proc}/stat") as f:
            lines = f.read().splitlines()
    except OSError:
        return None
    out = {}
    for line in lines:
        name, _, rest = line.partition(" ")
        if name.startswith("cpu") and name[3:].isdigit():
            out[name] = [int(v) for v in rest.split()]
    return out or None


def steal_pct(before: dict[str, list[int]] | None, after: dict[str, list[int]] | None) -> dict | None:
    """The share of each CPU's time the hypervisor gave to someone else (``steal``, the 8th
    counter) between two :func:`cpu_ticks`: time our vCPU was runnable and no program on it ran."""
    if before is None or after is None:
        return None
    out = {}
    for cpu, a in after.items():
        b = before.get(cpu)
        if b is None or len(a) < 8 or len(b) < 8:
            continue
        total = sum(a[:8]) - sum(b[:8])  # guest time is already inside user/nice
        out[cpu] = round(100.0 * (a[7] - b[7]) / total, 2) if total > 0 else 0.0
    return out or None
