"""Smoke test of `haptics bench bus` with small sizes: three processes, all keys, nothing lost."""

from __future__ import annotations

import argparse

from tools.bench import bus as bench_bus
from tools.buslog import busload


def test_bench_bus_small() -> None:
    args = argparse.Namespace(rtt_samples=200, burst=1000, capture_s=0.3, cpu=None, no_pin=False)
    r = bench_bus.run(args)
    for key in ("hub_rtt_us_p50", "hub_rtt_us_p99", "hub_frames_per_s", "bus_load_pct"):
        assert isinstance(r[key], int | float) and r[key] > 0, key
    assert r["hub_rtt_samples"] == 200 and r["hub_burst_lost"] == 0
    assert r["hub_rtt_us_p50"] <= r["hub_rtt_us_p99"]
    assert r["bus_load_pct"] == round(busload.schedule_load()["load_pct_worst"], 2)
    # the captured schedule measures close to the arithmetic (loose: the paced sender may lag)
    assert 0.5 * r["bus_load_pct"] < r["bus_load_measured_pct_worst"] < 1.5 * r["bus_load_pct"]
    assert r["bus_load_measured_pct_exact"] <= r["bus_load_measured_pct_worst"]
