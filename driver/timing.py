"""Loop timing statistics, the way ros2_control exposes them: periodicity, execution time, overruns.

Per cycle the loop calls :meth:`LoopTiming.record` with the frame's arrival time and the time the
command left (``perf_counter_ns``). That costs a few hundred ns and allocates nothing: every number
goes into fixed-size 1 µs histograms (``array('q')``) and integer counters, so the percentiles of a
run of any length are available without storing samples. Percentiles are read back at 1 µs
resolution (the bin's midpoint), exact maxima are kept separately.

Definitions (``dt`` the nominal period):

* **compute** — arrival of the ENCODER frame → BRAKE_CMD sent (decode, ControlStep, encode, send);
* **period** — time between the arrivals of two consecutive samples (counter step 1);
  **jitter** = |period − dt|. Samples after a missed frame give no period;
* **overrun** — a cycle whose compute time exceeded the budget (default: one period);
* **missed** — samples the device sent that never arrived (counter jumped by more than one);
* **stale** — frames with an old or repeated counter (discarded);
* **timeouts** — the timer fallback fired: no frame within the frame timeout.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

import numpy as np

_BIN_NS = 1000  # 1 µs bins
_BINS = 20_000  # 0 .. 20 ms; anything longer lands in the last bin (the max is kept exactly)


def _new_hist() -> array:
    return array("q", bytes(8 * _BINS))


def hist_percentile(hist: np.ndarray, q: float) -> float:
    """The q-th percentile (0..100) of the values binned in ``hist`` (1 µs bins), in µs."""
    n = int(hist.sum())
    if n == 0:
        return float("nan")
    rank = max(1, int(np.ceil(q / 100.0 * n)))  # nearest-rank definition
    b = int(np.searchsorted(np.cumsum(hist), rank))
    return b + 0.5


@dataclass
class TimingSnapshot:
    """A copy of the statistics at one moment (subtract two for a window)."""

    cycles: int
    overruns: int
    missed: int
    stale: int
    timeouts: int
    periods: int
    period_sum_ns: int
    period_min_ns: int
    period_max_ns: int
    compute_max_ns: int
    jitter_max_ns: int
    compute_hist: np.ndarray
    jitter_hist: np.ndarray

    def minus(self, old: TimingSnapshot) -> TimingSnapshot:
        """Statistics of the window since ``old`` (maxima/minima: of the whole run)."""
        return TimingSnapshot(
            self.cycles - old.cycles, self.overruns - old.overruns, self.missed - old.missed,
            self.stale - old.stale, self.timeouts - old.timeouts, self.periods - old.periods,
            self.period_sum_ns - old.period_sum_ns, self.period_min_ns, self.period_max_ns,
            self.compute_max_ns, self.jitter_max_ns, self.compute_hist - old.compute_hist,
            self.jitter_hist - old.jitter_hist)

    def summary(self) -> dict:
        """Numbers in µs (and %), as the bench and the exit table report them."""
        ch, jh = self.compute_hist, self.jitter_hist
        cyc = max(self.cycles, 1)
        return {
            "cycles": self.cycles,
            "compute_us": {"p50": hist_percentile(ch, 50), "p99": hist_percentile(ch, 99),
                           "max": self.compute_max_ns / 1000.0 if self.cycles else float("nan")},
            "period_jitter_us": {"p50": hist_percentile(jh, 50), "p99": hist_percentile(jh, 99),
                                 "max": self.jitter_max_ns / 1000.0 if self.periods else float("nan")},
            "period_us": {
                "mean": self.period_sum_ns / self.periods / 1000.0 if self.periods else float("nan"),
                "min": self.period_min_ns / 1000.0 if self.periods else float("nan"),
                "max": self.period_max_ns / 1000.0 if self.periods else float("nan")},
            "overruns": self.overruns,
            "overrun_pct": 100.0 * self.overruns / cyc,
            "missed_frames": self.missed,
            "stale_frames": self.stale,
            "timeouts": self.timeouts,
        }


class LoopTiming:
    """Cycle statistics of a loop with nominal period ``period`` [s] and compute ``budget`` [s]."""

    def __init__(self, period: float = 1e-3, budget: float | None = None) -> None:
        if not period > 0:
            raise ValueError(f"loop period must be > 0 s, got {period!r}")
        budget = period if budget is None else budget
        if not budget > 0:
            raise ValueError(f"compute budget must be > 0 s, got {budget!r}")
        self.period_ns = int(round(period * 1e9))
        self.budget_ns = int(round(budget * 1e9))
        self.reset()

    def reset(self) -> None:
        self.cycles = self.overruns = self.missed = self.stale = self.timeouts = 0
        self.periods = self.period_sum_ns = 0
        self.period_min_ns = 1 << 62
        self.period_max_ns = 0
        self.compute_max_ns = self.jitter_max_ns = 0
        self.compute_hist = _new_hist()
        self.jitter_hist = _new_hist()
        self._last_arrival = -1

    def record(self, arrival_ns: int, done_ns: int, step: int = 1) -> int:
        """One control cycle; ``step`` = counter advance since the last sample (0: first/resync).

        Returns the compute time [ns]."""
        c = done_ns - arrival_ns
        self.cycles += 1
        if c > self.budget_ns:
            self.overruns += 1
        if c > self.compute_max_ns:
            self.compute_max_ns = c
        b = c // _BIN_NS
        self.compute_hist[b if b < _BINS else _BINS - 1] += 1
        if step > 1:
            self.missed += step - 1
        last = self._last_arrival
        if step == 1 and last >= 0:
            p = arrival_ns - last
            self.periods += 1
            self.period_sum_ns += p
            if p < self.period_min_ns:
                self.period_min_ns = p
            if p > self.period_max_ns:
                self.period_max_ns = p
            j = p - self.period_ns
            if j < 0:
                j = -j
            if j > self.jitter_max_ns:
                self.jitter_max_ns = j
            b = j // _BIN_NS
            self.jitter_hist[b if b < _BINS else _BINS - 1] += 1
        self._last_arrival = arrival_ns
        return c

    def forget_period(self) -> None:
        """The next sample starts a new period measurement (after a stall or a resync)."""
        self._last_arrival = -1

    def snapshot(self) -> TimingSnapshot:
        return TimingSnapshot(
            self.cycles, self.overruns, self.missed, self.stale, self.timeouts, self.periods,
            self.period_sum_ns, self.period_min_ns, self.period_max_ns, self.compute_max_ns,
            self.jitter_max_ns, np.frombuffer(self.compute_hist, dtype=np.int64).copy(),
            np.frombuffer(self.jitter_hist, dtype=np.int64).copy())

    def summary(self) -> dict:
        return self.snapshot().summary()


def status_line(window: TimingSnapshot, seconds: float) -> str:
    """One line for the last window: rate, compute p50/p99/max, jitter p99, overruns, frame faults."""
    s = window.summary()
    c, j = s["compute_us"], s["period_jitter_us"]
    rate = window.cycles / seconds if seconds > 0 else float("nan")
    return (f"{rate:6.0f} Hz  compute p50 {c['p50']:5.1f} p99 {c['p99']:6.1f} max {c['max']:7.1f} µs  "
            f"jitter p99 {j['p99']:6.1f} µs  overruns {window.overruns}  missed {window.missed}  "
            f"stale {window.stale}  timeouts {window.timeouts}")


def format_table(summary: dict) -> str:
    """The full statistics at exit, one quantity per line."""
    c, j, p = summary["compute_us"], summary["period_jitter_us"], summary["period_us"]
    rows = [
        ("cycles", f"{summary['cycles']}"),
        ("compute [µs]", f"p50 {c['p50']:.1f}   p99 {c['p99']:.1f}   max {c['max']:.1f}"),
        ("period [µs]", f"mean {p['mean']:.1f}   min {p['min']:.1f}   max {p['max']:.1f}"),
        ("period jitter [µs]", f"p50 {j['p50']:.1f}   p99 {j['p99']:.1f}   max {j['max']:.1f}"),
        ("overruns", f"{summary['overruns']} ({summary['overrun_pct']:.3f} %)"),
        ("missed frames", f"{summary['missed_frames']}"),
        ("stale frames", f"{summary['stale_frames']}"),
        ("timer timeouts", f"{summary['timeouts']}"),
    ]
    for key in ("stale_events", "reboots_noticed", "telemetry_dropped", "send_errors"):
        if key in summary:
            rows.append((key.replace("_", " "), f"{summary[key]}"))
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)
