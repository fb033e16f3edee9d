"""``haptics bench NAME --json PATH``: benchmarks that write their numbers as JSON.

Each benchmark is a function ``run(args) -> dict`` registered in ``BENCHES`` as
"module:function"; it may add its own options through ``add_args(parser)`` next to it
(same module, named ``add_<function>_args``). Numbers are medians / p99 of one run on this
machine: compare ratios measured in one run, not absolute values across machines.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

#: bench name -> (module:function, one-line help)
BENCHES = {
    "bus": ("tools.bench.bus:run", "hub round trip and throughput, CAN bus load (schedule and capture)"),
    "offline": ("tools.bench.offline:run", "offline pipeline (plant + observers [+ brakes + controller])"),
    "controller": ("tools.bench.controller:run", "force-approximation controller, per-call cost (≤ 50 µs)"),
    "brake": ("firmware_sim.brake:bench_brake", "Preisach brake and host compensator, µs per 1 ms sample"),
    "kalman": ("tools.bench.kalman:run", "Kalman velocity filter vs filterpy per cycle; --tune: the q rule"),
    "estimator": ("tools.bench.estimator_cycle:run", "jkf, jkf_rate estimators per cycle (≤ 100 µs p99)"),
    "loop": ("tools.bench.loop:run", "control daemon in real time vs the emulator in another process"),
    "faults": ("tools.bench.faults:run", "fault campaign: loss, duplicates, delays, SIGKILL, reboot, fuzz"),
    "app": ("tools.bench.app:run", "the loop with and without an app at 1000 Hz (paired), app round trip"),
}


def _resolve(spec: str):
    mod, fn = spec.split(":")
    m = importlib.import_module(mod)
    return getattr(m, fn), getattr(m, f"add_{fn}_args", None)


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="run a benchmark and write its numbers as JSON",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    bsub = p.add_subparsers(dest="bench", metavar="NAME", required=True)
    for name, (spec, helptext) in BENCHES.items():
        bp = bsub.add_parser(name, help=helptext)
        bp.add_argument("--json", metavar="PATH", help="write the results to this JSON file")
        bp.set_defaults(func=run, bench_spec=spec)
        try:
            _, add_args = _resolve(spec)
        except ImportError:
            add_args = None
        if add_args is not None:
            add_args(bp)


def run(args) -> int:
    fn, _ = _resolve(args.bench_spec)
    result = fn(args)
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n")
        print(f"wrote {path}", file=sys.stderr)
    return 0
