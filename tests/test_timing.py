"""Loop statistics: histogram percentiles against numpy on the raw samples, counters by hand."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from driver.bus import rt
from driver.timing import LoopTiming, format_table, hist_percentile, status_line


def test_histogram_percentiles_match_numpy_within_one_bin() -> None:
    rng = np.random.default_rng(3)
    us = np.concatenate([rng.gamma(4.0, 12.0, 20_000), rng.uniform(200, 900, 200)])  # a tail
    hist = np.bincount(np.floor(us).astype(int), minlength=20_000)
    for q in (50, 90, 99, 99.9):
        # nearest-rank percentile of the raw data, the same definition, to 1 µs bin resolution
        exact = np.percentile(us, q, method="inverted_cdf")
        assert abs(hist_percentile(hist, q) - exact) <= 0.5 + 1e-9, q


def test_record_counts_compute_jitter_overruns_and_missed_frames() -> None:
    tm = LoopTiming(period=1e-3, budget=200e-6)
    arrivals = [0, 1_000_000, 2_010_000, 2_990_000, 5_000_000]  # ns; the 4th→5th skips a sample
    steps = [0, 1, 1, 1, 2]
    computes = [50_000, 250_000, 60_000, 70_000, 80_000]  # ns; one over the 200 µs budget
    for a, s, c in zip(arrivals, steps, computes, strict=True):
        assert tm.record(a, a + c, s) == c
    s = tm.summary()
    assert s["cycles"] == 5
    assert s["overruns"] == 1 and s["overrun_pct"] == pytest.approx(20.0)
    assert s["missed_frames"] == 1
    # periods only between consecutive samples: 1000, 1010, 980 µs -> jitter 0, 10, 20 µs
    assert s["period_us"]["mean"] == pytest.approx((1000 + 1010 + 980) / 3)
    assert s["period_us"]["min"] == pytest.approx(980) and s["period_us"]["max"] == pytest.approx(1010)
    assert s["period_jitter_us"]["max"] == pytest.approx(20.0)
    assert s["period_jitter_us"]["p50"] == pytest.approx(10.5)  # bin [10, 11) µs
    assert s["compute_us"]["max"] == pytest.approx(250.0)
    assert s["compute_us"]["p50"] == pytest.approx(70.5)


def test_window_difference_and_text() -> None:
    tm = LoopTiming(1e-3)
    for i in range(100):
        tm.record(i * 1_000_000, i * 1_000_000 + 30_000, 0 if i == 0 else 1)
    first = tm.snapshot()
    for i in range(100, 150):
        tm.record(i * 1_000_000, i * 1_000_000 + 2_000_000, 1)  # every one an overrun
    w = tm.snapshot().minus(first)
    assert w.cycles == 50 and w.overruns == 50
    assert w.summary()["compute_us"]["p50"] == pytest.approx(2000.5)
    line = status_line(w, 0.05)
    assert "overruns 50" in line and "1000 Hz" in line
    table = format_table({**tm.summary(), "stale_events": 2})
    assert "overruns" in table and "stale events" in table and "2" in table


def test_forget_period_skips_the_gap() -> None:
    tm = LoopTiming(1e-3)
    tm.record(0, 10, 0)
    tm.forget_period()
    tm.record(50_000_000, 50_000_010, 1)  # 50 ms later, after a stall: not a period
    assert math.isnan(tm.summary()["period_us"]["max"])  # no period measured yet
    tm.record(51_000_000, 51_000_010, 1)
    assert tm.summary()["period_us"]["max"] == pytest.approx(1000.0)


def test_bad_period_is_refused() -> None:
    with pytest.raises(ValueError, match="period"):
        LoopTiming(0.0)


def test_machine_floor_probe_uses_the_daemon_definitions():
    from tools.bench.machine_floor import probe

    out = probe(0.3, work_us=50.0)
    assert 150 <= out["cycles"] <= 301  # a 1 kHz grid for 0.3 s (stalls may re-anchor it)
    c = out["compute_us"]
    assert 10.0 <= c["p50"] <= c["p99"] <= c["max"]  # the ~50 µs workload was measured
    assert out["period_jitter_us"]["p50"] <= out["period_jitter_us"]["p99"]
    assert 0.0 <= out["overrun_pct"] <= 100.0
    assert out["stalls"]["per_s_over_100us"] >= out["stalls"]["per_s_over_1ms"] >= 0.0


def test_chain_floor_probe_receives_a_1khz_sender_in_another_process():
    from tools.bench.machine_floor import chain_probe

    out = chain_probe(0.4)
    # every deadline's line arrives, as its own period or counted as missed (several in one read)
    assert 200 <= out["cycles"] + out["missed_frames"] <= 401
    j = out["period_jitter_us"]
    assert 0.0 <= j["p50"] <= j["p99"] <= j["max"] + 1.0


def test_chain_floor_probe_shared_runs_the_sender_on_the_receivers_cpu():
    from tools.bench.machine_floor import chain_probe

    cpu = max(os.sched_getaffinity(0))
    before = os.sched_getaffinity(0), os.sched_getscheduler(0)
    out = chain_probe(0.4, cpu, shared=True, rt_priority=10)
    assert out["placement"] == "shared" and out["sender_cpus"] == [cpu]  # as the sender itself saw it
    # the receiver blocks, so a sender spinning on the same CPU still gets every line through
    assert 200 <= out["cycles"] + out["missed_frames"] <= 401
    assert (os.sched_getaffinity(0), os.sched_getscheduler(0)) == before  # put back as it was
    assert out["fifo"] == (rt.fifo_refusal(10) is None)
    if len(before[0]) > 1:  # apart: the sender anywhere but there
        apart = chain_probe(0.2, cpu)
        assert apart["placement"] == "apart" and cpu not in apart["sender_cpus"]
