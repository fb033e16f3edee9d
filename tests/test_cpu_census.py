"""tools/bench/cpu_census.py: other threads' CPU time and runs, checked against the threads' own clocks."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest

from tools.bench import cpu_census

pytestmark = pytest.mark.skipif(cpu_census.snapshot() is None,
                                reason="needs Linux /proc/PID/task/TID/schedstat")

# a child whose worker thread wakes 25 times and burns ~4 ms of CPU each time, then reports its own
# thread CPU clock (CLOCK_THREAD_CPUTIME_ID: independent of schedstat) and native tid
_CHILD = textwrap.dedent("""
    import sys, threading, time
    def work():
        for _ in range(25):
            time.sleep(0.01)
            spins, end = 0, time.thread_time() + 0.004
            while time.thread_time() < end:  # burn CPU (the thread's own clock says how much)
                spins += 1
        print(threading.get_native_id(), time.thread_time(), flush=True)
        sys.stdin.read()  # stay alive (listed in /proc) until the parent has taken its snapshot
    th = threading.Thread(target=work)
    th.start()
    th.join()
""")


def test_a_waking_thread_is_counted_with_its_own_cpu_time_and_wakeups():
    before = cpu_census.snapshot()
    child = subprocess.Popen([sys.executable, "-c", _CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True)
    try:
        assert child.stdout is not None
        tid_s, cpu_s = child.stdout.readline().split()
        after = cpu_census.snapshot()
    finally:
        child.communicate("", timeout=30)
    tid, cpu = int(tid_s), float(cpu_s)
    got = cpu_census.others(before, after, 1.0, exclude_pids=[os.getpid()], top=10_000)
    assert got is not None
    row = next(r for r in got["threads"] if r["tid"] == tid)  # a thread born in between counts from 0
    assert row["pid"] == child.pid
    assert row["cpu_ms"] == pytest.approx(cpu * 1e3, rel=0.05, abs=1.0)
    assert 90 <= row["cpu_ms"] <= 500  # 25 × 4 ms of burning
    assert row["runs_per_s"] >= 25  # each sleep ends in a new run on a CPU
    assert got["cpu_ms_total"] >= row["cpu_ms"]


def test_excluded_processes_are_left_out_and_rows_are_sorted():
    before = cpu_census.snapshot()
    spins, end = 0, time.thread_time() + 0.05
    while time.thread_time() < end:  # this process burns 50 ms
        spins += 1
    after = cpu_census.snapshot()
    mine = cpu_census.others(before, after, 1.0, top=10_000)
    assert mine is not None and any(r["pid"] == os.getpid() and r["cpu_ms"] >= 45 for r in mine["threads"])
    left = cpu_census.others(before, after, 1.0, exclude_pids=[os.getpid()], top=10_000)
    assert left is not None and all(r["pid"] != os.getpid() for r in left["threads"])
    ms = [r["cpu_ms"] for r in left["threads"]]
    assert ms == sorted(ms, reverse=True)


def test_no_counters_gives_none(tmp_path):
    assert cpu_census.snapshot(str(tmp_path / "missing")) is None
    assert cpu_census.snapshot(str(tmp_path)) is None  # a /proc with no processes in it
    assert cpu_census.others(None, {}, 1.0) is None


def test_steal_share_per_cpu_from_proc_stat(tmp_path) -> None:
    stat = tmp_path / "stat"
    stat.write_text("cpu  10 0 10 100 0 0 0 4 0 0\ncpu0 5 0 5 50 0 0 0 2 0 0\ncpu1 5 0 5 50 0 0 0 2 0 0\n")
    before = cpu_census.cpu_ticks(str(tmp_path))
    assert set(before) == {"cpu0", "cpu1"}  # the all-CPU line is not a CPU
    # 200 ticks pass on each CPU: cpu0 loses 10 of them to the hypervisor, cpu1 none
    stat.write_text("cpu  0\ncpu0 95 0 5 150 0 0 0 12 0 0\ncpu1 55 0 55 150 0 0 0 2 0 0\n")
    assert cpu_census.steal_pct(before, cpu_census.cpu_ticks(str(tmp_path))) == {"cpu0": 5.0, "cpu1": 0.0}
    assert cpu_census.cpu_ticks(str(tmp_path / "none")) is None
    assert cpu_census.steal_pct(None, before) is None
    real = cpu_census.cpu_ticks()
    assert real is not None and len(real) >= len(os.sched_getaffinity(0))  # every CPU we may run on
    time.sleep(0.05)
    assert all(0.0 <= v <= 100.0 for v in cpu_census.steal_pct(real, cpu_census.cpu_ticks()).values())
