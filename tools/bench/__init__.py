"""``haptics bench NAME --json PATH``: benchmarks that write their numbers as JSON.

Each benchmark is a function ``run(args) -> dict`` registered in ``BENCHES`` as
"module:function"; it may add its own options through ``add_args(parser)`` next to it
(same module, named ``add_<function>_args``), and give its own markdown table through
``markdown_<function>(result) -> str`` (otherwise ``--markdown`` lists every number of the JSON).
Numbers are medians / p99 of one run on this machine: compare ratios measured in one run, not
absolute values across machines. Every JSON also carries ``machine_ref_us`` and ``stages_us``
(:mod:`tools.bench.reference`): the machine's speed in that run, and one host cycle stage by stage,
and ``steal_pct``: each CPU's share of the bench's time the hypervisor took (``/proc/stat``; None
where there is no such file), to judge a timing by.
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
    "memory": ("tools.bench.memory:run", "daemon RSS at 1 and 10 min, with/without telemetry and an app"),
}


def _resolve(spec: str):
    mod, fn = spec.split(":")
    m = importlib.import_module(mod)
    return getattr(m, fn), getattr(m, f"add_{fn}_args", None)


def _leaves(d, prefix: str = ""):
    """(dotted key, value) of every number, string and bool in a JSON document."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, f"{prefix}{k}.")
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _leaves(v, f"{prefix}{i}.")
    elif d is None or isinstance(d, bool | int | float | str):
        yield prefix[:-1], d


def markdown_of(spec: str, result: dict, argv: list[str] | None = None) -> str:
    """The bench's markdown table (its own, or every leaf of the JSON), with its provenance."""
    from tools.markdown import provenance, table

    mod, fn = spec.split(":")
    own = getattr(importlib.import_module(mod), f"markdown_{fn}", None)
    if own is not None:
        body = own(result)
    else:
        body = table(["quantity", "value"], [(k, f"{v:.4g}" if isinstance(v, float) else v)
                                             for k, v in _leaves(result)])
    steal = result.get("steal_pct") if isinstance(result, dict) else None
    extra = f"steal {steal}" if steal is not None else ""
    return provenance(argv, extra) + "\n\n" + body


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="run a benchmark and write its numbers as JSON",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    bsub = p.add_subparsers(dest="bench", metavar="NAME", required=True)
    for name, (spec, helptext) in BENCHES.items():
        bp = bsub.add_parser(name, help=helptext)
        bp.add_argument("--json", metavar="PATH", help="write the results to this JSON file")
        bp.add_argument("--markdown", metavar="PATH[#BLOCK]",
                        help="also write the results as a markdown table (for the docs): a whole file, "
                             "or the block between '<!-- BLOCK -->' and '<!-- /BLOCK -->' of a file")
        bp.set_defaults(func=run, bench_spec=spec)
        try:
            _, add_args = _resolve(spec)
        except ImportError:
            add_args = None
        if add_args is not None:
            add_args(bp)


def run(args) -> int:
    if args.markdown:
        from tools.markdown import MarkdownTargetError, check

        try:
            check(args.markdown)
        except MarkdownTargetError as err:
            print(f"haptics bench: error: {err}", file=sys.stderr)
            return 2
    from tools.bench import cpu_census
    from tools.bench.reference import machine_ref_us, stages_us

    fn, _ = _resolve(args.bench_spec)
    ref = machine_ref_us()  # before the bench, in the same run: a day's machine speed
    ticks0 = cpu_census.cpu_ticks()
    result = fn(args)
    if isinstance(result, dict):
        # a bench that times its own stretch (loop, app) keeps its own figure
        result.setdefault("steal_pct", cpu_census.steal_pct(ticks0, cpu_census.cpu_ticks()))
        result.setdefault("machine_ref_us", ref)
        result.setdefault("stages_us", stages_us())
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n")
        print(f"wrote {path}", file=sys.stderr)
    if args.markdown:
        from tools.markdown import MarkdownTargetError, write

        try:
            print(f"wrote {write(args.markdown, markdown_of(args.bench_spec, result, args.argv))}",
                  file=sys.stderr)
        except MarkdownTargetError as err:
            print(f"haptics bench: error: {err}", file=sys.stderr)
            return 2
    return 0
