"""The machine's own timing floor: what a loop that does almost nothing gets on this machine.

A real-time target (jitter p99, compute p99, overruns) can only be met if the machine lets a
trivial loop meet it. ``probe()`` runs, in this process and with the daemon's definitions
(driver/timing.py), a 1 kHz loop on absolute deadlines (sleep, then spin the last ``spin``
seconds) whose "compute" is a fixed pure-Python workload of about ``work_us`` µs, and counts the
CPU stalls a busy loop sees (gaps between two clock reads > 100 µs / > 1 ms: the vCPU taken away
by the hypervisor, an interrupt storm, another process). ``haptics bench loop`` runs it right
before the daemon, so both numbers come from the same run on the same machine.
"""

from __future__ import annotations

import time

from driver.timing import LoopTiming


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
