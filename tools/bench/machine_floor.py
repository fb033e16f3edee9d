"""The machine's own timing floor: what a loop that does almost nothing gets on this machine.

A real-time target (jitter p99, compute p99, overruns) can only be met if the machine lets a
trivial loop meet it. ``probe()`` runs, in this process and with the daemon's definitions
(driver/timing.py), a 1 kHz loop on absolute deadlines (sleep, then spin the last ``spin``
seconds) whose "compute" is a fixed pure-Python workload of about ``work_us`` µs, and counts the
CPU stalls a busy loop sees (gaps between two clock reads > 100 µs / > 1 ms: the vCPU taken away
by the hypervisor, an interrupt storm, another process). ``haptics bench loop`` runs it right
before the daemon, so both numbers come from the same run on the same machine.

``chain_probe()`` is the floor of the period jitter a host in one process can see from a device in
ANOTHER: a child process busy-waits to 1 kHz deadlines and sends one ENCODER-sized socketcand line
per deadline over loopback TCP (nothing else: no plant, no python-can); this process busy-polls
the socket and records the arrivals with the daemon's definitions. Both processes are exposed to
the machine's stalls, so it is the number the daemon's jitter must be compared with.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from driver.timing import LoopTiming

ROOT = Path(__file__).resolve().parents[2]

_LINE = b"< frame 101 1700000000.000000 0011223344 >"


def _calibrate(work_us: float) -> int:
    n = 20_000
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter_ns()
        for _ in range(n):
            pass
        best = min(best, time.perf_counter_ns() - t0)
    return max(1, int(n * work_us * 1e3 / best))


def stalls(duration: float = 1.0) -> dict:
    """Busy loop for ``duration`` s: gaps between consecutive clock reads."""
    pc = time.perf_counter_ns
    end = pc() + int(duration * 1e9)
    prev = pc()
    g100 = g1000 = 0
    worst = 0
    while True:
        now = pc()
        gap = now - prev
        prev = now
        if gap > 100_000:
            g100 += 1
            if gap > 1_000_000:
                g1000 += 1
            worst = max(worst, gap)
        if now >= end:
            break
    return {"per_s_over_100us": g100 / duration, "per_s_over_1ms": g1000 / duration,
            "max_us": worst / 1e3}


def probe(duration: float = 5.0, period: float = 1e-3, work_us: float = 50.0, spin: float = 2e-4) -> dict:
    """Timing summary (as the daemon's) of a do-nothing 1 kHz loop, plus the busy-loop stalls."""
    n_work = _calibrate(work_us)
    timing = LoopTiming(period)
    pc = time.perf_counter_ns
    per = int(period * 1e9)
    sp = int(spin * 1e9)
    deadline = pc() + per
    end = deadline + int(duration * 1e9)
    while deadline < end:
        left = deadline - sp - pc()
        if left > 0:
            time.sleep(left * 1e-9)
        while pc() < deadline:
            pass
        arrival = pc()
        for _ in range(n_work):
            pass
        timing.record(arrival, pc())
        deadline += per
        if arrival - deadline > 5 * per:  # fell far behind (a long stall): re-anchor, no burst
            deadline = arrival + per
            timing.forget_period()
    out = timing.summary()
    keep = ("cycles", "compute_us", "period_jitter_us", "overrun_pct")
    return {**{k: out[k] for k in keep}, "work_us": work_us, "duration_s": duration,
            "stalls": stalls(min(duration, 2.0))}


def _send_child(port: int, duration: float, cpu: int | None, shared: bool = False) -> None:
    """The sender: one line per 1 ms deadline, busy-waiting to each (runs in the child), on
    ``cpu`` itself (``shared``) or on the other CPUs."""
    from driver.bus.rt import companion_cpus

    cpus = companion_cpus(cpu, shared)
    if cpus:
        os.sched_setaffinity(0, cpus)
    print(",".join(map(str, sorted(os.sched_getaffinity(0)))), flush=True)  # where it runs, for the parent
    so = socket.create_connection(("127.0.0.1", port))
    so.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    pc = time.perf_counter_ns
    nxt = pc() + 1_000_000
    end = nxt + int(duration * 1e9)
    while nxt < end:
        while pc() < nxt:
            pass
        so.sendall(_LINE)
        nxt += 1_000_000
        if pc() > nxt + 5_000_000:  # a long stall: re-anchor, no burst
            nxt = pc() + 1_000_000
    so.close()


def chain_probe(duration: float = 5.0, cpu: int | None = None, shared: bool = False,
                rt_priority: int = 0) -> dict:
    """Arrival jitter of a do-nothing 1 kHz sender in another process (receiver pinned to ``cpu``).

    As ``haptics bench loop`` places its two processes: apart (default), the sender on the other
    CPUs and this process busy-polling; ``shared``, the sender on ``cpu`` too and this process
    blocking in ``recv`` at SCHED_FIFO ``rt_priority`` (0: normal priority), so each line preempts it.
    The receiver is prepared as the daemon's loop is (``driver.bus.rt.apply``) and put back after."""
    from driver import rt

    timing = LoopTiming(1e-3)
    pc = time.perf_counter_ns
    st = None
    child = conn = None
    try:
        with socket.socket() as ls:
            ls.bind(("127.0.0.1", 0))
            ls.listen(1)
            ls.settimeout(30.0)
            child = subprocess.Popen([sys.executable, "-c",
                                      "import sys; from tools.bench.machine_floor import _send_child; "
                                      "_send_child(int(sys.argv[1]), float(sys.argv[2]), "
                                      "None if sys.argv[3] == '-' else int(sys.argv[3]), sys.argv[4] == '1')",
                                      str(ls.getsockname()[1]), str(duration),
                                      "-" if cpu is None else str(cpu), "1" if shared else "0"],
                                     stdout=subprocess.PIPE, text=True,
                                     cwd=ROOT)
            conn, _ = ls.accept()
        # the daemon's own preparation (a refusal warns and runs on), undone below
        st = rt.apply(rt_priority if shared and rt_priority else None, cpu, freeze=False)
        pending = b""
        conn.setblocking(shared)
        while True:
            try:
                data = conn.recv(4096)
            except BlockingIOError:
                continue
            now = pc()
            if not data:
                break
            pending += data
            n = pending.count(b">")
            pending = pending[pending.rfind(b">") + 1:]
            if n:  # several lines in one read: the earlier ones were late, count them as missed
                timing.record(now, now, n)
    finally:
        if conn is not None:
            conn.close()
        if st is not None:
            rt.restore(st)
        sender_cpus = ""
        if child is not None:
            try:
                sender_cpus = child.communicate(timeout=10)[0]
            except subprocess.TimeoutExpired:
                child.kill()
                sender_cpus = child.communicate()[0]
    out = timing.summary()
    return {"cycles": out["cycles"], "period_jitter_us": out["period_jitter_us"],
            "missed_frames": out["missed_frames"], "duration_s": duration,
            "placement": "shared" if shared else "apart", "fifo": bool(st and st.fifo),
            "sender_cpus": _cpus(sender_cpus)}


def _cpus(line: str) -> list[int] | None:
    """The sender's "0,1" report; None if it said nothing (it failed before)."""
    words = line.split()
    return [int(c) for c in words[0].split(",")] if words else None
