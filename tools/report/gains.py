"""``haptics gains``: the paper's observers' gains with encoders, swept — where the encoder rule of
``estimator/registry.py`` comes from.

For each encoder resolution, each gain on the grid runs S1–S6 (S5 and S6 with the host's
hysteresis inverse) behind the Kalman velocity filter and is scored by the mean of its direction
and magnitude errors relative to the paper's. The rule is the 14-bit best, doubling every two bits.
"""

from __future__ import annotations

import argparse
import sys

from estimator.metrics import table3
from estimator.observers import NDO, MomentumObserver
from estimator.registry import encoder_gain
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.offline import run_scenario, scenario_params

GRID = {"momentum": (20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0),
        "ndo_best": (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4)}


def add_parser(sub) -> None:
    p = sub.add_parser("gains", help="sweep the paper observers' gains with encoders (the encoder rule)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bits", default="12,14,16", metavar="LIST",
                   help="encoder resolutions (default 12,14,16)")
    p.add_argument("--markdown", metavar="PATH[#BLOCK]", help="also write the table for the docs")
    p.set_defaults(func=run)


def score(kind: str, gain: float, bits: int) -> float:
    """Mean of (direction / paper, magnitude / paper) over S1–S6, S5/S6 compensated."""
    sen = Sensing("encoder_kalman", bits)
    rel = []
    for scn in paper_scenarios().values():
        if scn.paper is None:
            continue
        obs = (MomentumObserver(gain, scenario_params(scn).c_d) if kind == "momentum" else NDO(gain))
        m = table3(*(lambda r: (r.t, r.F_true, r.F_hat))(
            run_scenario(scn, kind, observer=obs, sensing=sen, compensated=scn.hysteresis)))
        rel += [m["mean_direction_error_deg"] / scn.paper.mean_direction_error_deg,
                m["mean_magnitude_error_pct"] / scn.paper.mean_magnitude_error_pct]
    return sum(rel) / len(rel)


def run(args) -> int:
    try:
        bits = [int(b) for b in args.bits.split(",")]
        if any(not 4 <= b <= 16 for b in bits):
            raise ValueError
    except ValueError:
        print(f"haptics gains: --bits: expected encoder resolutions 4..16, got {args.bits!r}",
              file=sys.stderr)
        return 2
    if args.markdown:
        from tools.markdown import MarkdownTargetError, check

        try:
            check(args.markdown)
        except MarkdownTargetError as err:
            print(f"haptics gains: error: {err}", file=sys.stderr)
            return 2
    tables = {}
    for kind, grid in GRID.items():
        rows = []
        for b in bits:
            scores = {g: score(kind, g, b) for g in grid}
            best = min(scores, key=scores.get)
            rule = encoder_gain(kind, b)
            rows.append([b, *(f"**{s:.2f}**" if g == best else f"{s:.2f}" for g, s in scores.items()),
                         f"{best:g}", f"{rule:g}"])
            print(f"{kind:<9} {b:>2} bit: " + "  ".join(f"{g:g}:{s:.2f}" for g, s in scores.items())
                  + f"  best {best:g}, rule {rule:g}", flush=True)
        tables[kind] = rows
    if args.markdown:
        from tools.markdown import provenance, table, write

        unit = {"momentum": "K [1/s]", "ndo_best": "c [kg·m²/s]"}
        parts = [provenance(getattr(args, "argv", None)), "Mean error relative to the paper (1: the "
                 "paper's) of each gain; the best in bold, and the encoder rule's gain."]
        for kind, rows in tables.items():
            parts.append(f"`{kind}`, {unit[kind]}:\n\n" + table(
                ["bits", *(f"{g:g}" for g in GRID[kind]), "best", "rule"], rows))
        print(f"wrote {write(args.markdown, chr(10).join(p + chr(10) for p in parts))}")
    return 0
