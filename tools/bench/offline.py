"""``haptics bench offline``: real-time factor of the offline pipeline, precise enough to see 10 %.

Runs the same code as ``haptics report`` (plant + ControlStep per sample) after a warm-up run of
every estimator (numba compilation excluded). Real-time factor = simulated time / wall time.

* ``realtime_factor`` — S2 (free motion, ``--duration`` s of it): plant + estimator, the slowest
  estimator's median.
* ``full_pipeline`` — S6 (hysteresis on): plant with stick–slip + particle brakes + estimator +
  force-approximation controller (+ the shadow controller call for the output-error metric),
  uncompensated and, for momentum, with the host's Preisach inverse.

**Precision.** One short run on this machine varies by 2× from minute to minute, so every case
runs in rounds, round-robin across the estimators (a slow minute hits them all), until each case's
interquartile range is within ``--target-spread`` of its median (at least ``--min-runs``, at most
``--max-runs`` runs). Each case reports min / median / max / IQR and its number of runs.

``--compare FILE.json`` prints each case's speed against a saved run of this bench, normalised by
the machine's pure-Python speed of each run (``machine_ref_us.python``):
ratio = (rtf_new · ref_new) / (rtf_old · ref_old); 1.10 is 10 % faster on the same machine speed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from estimator.scenario import paper_scenarios
from firmware_sim.offline import ESTIMATORS, identified_host_model, run_scenario, scenario_params


def add_run_args(p) -> None:
    p.add_argument("--scenario", type=int, default=2, help="free-motion scenario id (default 2)")
    p.add_argument("--full-scenario", type=int, default=6,
                   help="scenario for the full pipeline with brakes and controller (default 6)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds per run (default: the scenario's own)")
    p.add_argument("--estimators", metavar="LIST", default=",".join(ESTIMATORS),
                   help=f"comma-separated subset of {','.join(ESTIMATORS)} (default: all)")
    p.add_argument("--min-runs", type=int, default=3, help="runs per case at least (default 3)")
    p.add_argument("--max-runs", type=int, default=15, help="runs per case at most (default 15)")
    p.add_argument("--target-spread", type=float, default=0.05,
                   help="stop when each case's IQR / median is below this (default 0.05)")
    p.add_argument("--compare", metavar="FILE.json", help="print the ratio of each case to a saved run")
    p.add_argument("--repeats", type=int, default=None, help=argparse.SUPPRESS)  # old name of --min-runs


def _summary(rtfs: list[float]) -> dict:
    s = sorted(rtfs)
    q1, q3 = s[len(s) // 4], s[(3 * len(s)) // 4]
    med = statistics.median(s)
    return {"min": round(s[0], 3), "median": round(med, 3), "max": round(s[-1], 3),
            "iqr_over_median": round((q3 - q1) / med, 4), "runs": len(s)}


def _measure(cases: dict, min_runs: int, max_runs: int, target: float) -> dict[str, dict]:
    """Round-robin runs of every case until each one's IQR/median < target (module docstring)."""
    rtfs: dict[str, list[float]] = {name: [] for name in cases}
    while True:
        for name, fn in cases.items():
            if len(rtfs[name]) < max_runs:
                rtfs[name].append(fn())
        done = all(len(v) >= max_runs or (len(v) >= min_runs and _summary(v)["iqr_over_median"] < target)
                   for v in rtfs.values())
        if done:
            return {name: _summary(v) for name, v in rtfs.items()}


def run(args) -> dict:
    S = paper_scenarios()
    scn, full = S[args.scenario], S[args.full_scenario]
    if args.duration is not None:
        scn, full = scn.with_(duration=args.duration), full.with_(duration=args.duration)
    estimators = [e.strip() for e in args.estimators.split(",") if e.strip()]
    bad = [e for e in estimators if e not in ESTIMATORS]
    if bad:
        raise SystemExit(f"haptics bench offline: --estimators: unknown {bad[0]!r} "
                         f"(expected {', '.join(ESTIMATORS)})")
    min_runs = max(1, args.repeats if args.repeats is not None else args.min_runs)
    old = _load_saved(args.compare) if args.compare else None  # a bad file fails now, not after the runs
    identified_host_model(scenario_params(full))
    for est in estimators:  # compile the kernels: first calls excluded
        run_scenario(scn.with_(duration=0.05), est)
        run_scenario(full.with_(duration=0.05), est)
    run_scenario(full.with_(duration=0.05), "momentum", compensated=True)
    cases = {f"free/{e}": (lambda e=e: run_scenario(scn, e).realtime_factor) for e in estimators}
    cases.update({f"full/{e}": (lambda e=e: run_scenario(full, e).realtime_factor) for e in estimators})
    if "momentum" in estimators:
        cases["full/momentum_compensated"] = lambda: run_scenario(full, "momentum",
                                                                  compensated=True).realtime_factor
    got = _measure(cases, min_runs, max(min_runs, args.max_runs), args.target_spread)
    per = {e: got[f"free/{e}"] for e in estimators}
    fp = {e: got[f"full/{e}"] for e in estimators}
    out = {
        "scenario": scn.id,
        "duration_s": scn.duration,
        "pipeline": "plant (RK4, 1 kHz) + ControlStep (FK, model terms, estimator)",
        "realtime_factor": min(v["median"] for v in per.values()),
        "realtime_factor_by_estimator": {e: v["median"] for e, v in per.items()},
        "runs_by_estimator": per,
        "full_pipeline": {
            "scenario": full.id,
            "duration_s": full.duration,
            "pipeline": "plant with stick-slip + particle brakes + ControlStep with estimator and "
                        "force-approximation controller",
            "realtime_factor": min(v["median"] for v in fp.values()),
            "realtime_factor_by_estimator": {e: v["median"] for e, v in fp.items()},
            "runs_by_estimator": fp,
        },
        "target_spread": args.target_spread,
        "sample_period_s": scn.dt,
    }
    if "full/momentum_compensated" in got:
        comp = got["full/momentum_compensated"]["median"]
        out["full_pipeline"]["realtime_factor_compensated_momentum"] = comp
    if args.compare:
        from tools.bench.reference import machine_ref_us

        out["machine_ref_us"] = machine_ref_us()  # after the runs as well: the ratio uses this run's speed
        out["compare"] = compare(out, old, args.compare)
        print(format_compare(out["compare"]), file=sys.stderr)
    return out


def _medians(doc: dict) -> dict[str, float]:
    m = {f"free/{e}": v for e, v in doc.get("realtime_factor_by_estimator", {}).items()}
    m.update({f"full/{e}": v for e, v in doc.get("full_pipeline", {}).get("realtime_factor_by_estimator",
                                                                           {}).items()})
    return m


def _load_saved(path: str) -> dict:
    try:
        old = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise SystemExit(f"haptics bench offline: --compare {path}: cannot read a bench JSON "
                         f"({err})") from None
    if not isinstance(old, dict) or not (old.get("machine_ref_us") or {}).get("python"):
        raise SystemExit(f"haptics bench offline: --compare {path}: no machine_ref_us.python in it "
                         "(a run of this bench from before it was recorded cannot be normalised)")
    if not _medians(old):
        raise SystemExit(f"haptics bench offline: --compare {path}: no realtime_factor_by_estimator in it")
    return old


def compare(new: dict, old: dict, old_path: str) -> dict:
    """Each case's normalised speed ratio to a saved run (module docstring)."""
    ref_new = new["machine_ref_us"]["python"]
    ref_old = old["machine_ref_us"]["python"]
    a, b = _medians(new), _medians(old)
    rows = {k: {"old": b[k], "new": a[k], "ratio": round((a[k] * ref_new) / (b[k] * ref_old), 3)}
            for k in a if k in b}
    return {"against": str(old_path), "machine_ref_python_us": {"old": ref_old, "new": ref_new},
            "cases": rows}


def format_compare(cmp: dict) -> str:
    ref = cmp["machine_ref_python_us"]
    lines = [f"against {cmp['against']} (machine ref {ref['old']:.2f} → {ref['new']:.2f} µs; "
             "ratio > 1: faster at equal machine speed)",
             f"{'case':<30} {'old ×':>8} {'new ×':>8} {'ratio':>7}"]
    for k, r in cmp["cases"].items():
        lines.append(f"{k:<30} {r['old']:8.2f} {r['new']:8.2f} {r['ratio']:7.3f}")
    return "\n".join(lines)
