"""Issue 22's acceptance points for ``auto``, checked on the JSON of ``haptics report`` and
``haptics bench estimator`` runs: ``python -m tools.tune.acceptance REPORT.json ... [--bench B.json]``.

Every number comes from those files (the report's rows and its ``oracle`` entries: the best single
estimator of a row by mean direction error, and that estimator's magnitude error); nothing is run
here. ``--markdown PATH[#BLOCK]`` writes the table for the docs.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shlex
import sys
from pathlib import Path

AUTO = "auto"


def _rows(docs: list[dict]) -> list[dict]:
    return [r for d in docs for r in d["rows"]]


def _oracles(docs: list[dict]) -> list[dict]:
    return [o for d in docs for o in d.get("oracle", []) if AUTO in o]


def _tag(o: dict) -> str:
    return f"S{o['scenario']}{'c' if o['compensated'] else ''}"


def _bits(o: dict) -> str:
    return "ideal" if o["encoder_bits"] is None else f"{o['encoder_bits']} bit"


def points(docs: list[dict], bench: dict | None = None) -> list[tuple[str, str, bool | None]]:
    """(acceptance point, what was measured, met?) — None where the files hold no such run."""
    out: list[tuple[str, str, bool | None]] = []
    rows = [r for r in _rows(docs) if r["estimator"] == AUTO]
    at14 = {(r["scenario"], r["compensated"]): r for r in rows if r["encoder_bits"] == 14}
    for sid, comp, factor in ((1, False, 1.0), (2, False, 2.0), (4, False, 2.0), (6, True, 2.0)):
        r = at14.get((sid, comp))
        if r is None or "paper" not in r:
            out.append((f"S{sid}{'c' if comp else ''} beats the paper ×{factor:g} (14 bit)", "not run", None))
            continue
        p = r["paper"]
        rd = p["mean_direction_error_deg"] / r["mean_direction_error_deg"]
        rm = p["mean_magnitude_error_pct"] / r["mean_magnitude_error_pct"]
        out.append((f"S{sid}{'c' if comp else ''} beats the paper by ≥ {factor:g}× on both (14 bit)",
                    f"{r['mean_direction_error_deg']:.2f}° / {r['mean_magnitude_error_pct']:.2f} % vs paper "
                    f"{p['mean_direction_error_deg']:.2f}° / {p['mean_magnitude_error_pct']:.2f} % "
                    f"(paper/auto ×{rd:.2f} / ×{rm:.2f})", rd >= factor and rm >= factor))
    limits = {14: (1.15, 1.25), 12: (1.3, 1.3), 16: (1.3, 1.3), None: (1.5, 1.5)}
    for o in _oracles(docs):
        ld, lm = limits.get(o["encoder_bits"], (1.5, 1.5))
        q = o["ratio"]
        out.append((f"{_tag(o)} {_bits(o)}: ≤ {ld:g}× oracle dir, ≤ {lm:g}× mag",
                    f"×{q['direction']:.2f} / ×{q['magnitude']:.2f} (oracle {o['estimator']} "
                    f"{o['mean_direction_error_deg']:.2f}° / {o['mean_magnitude_error_pct']:.2f} %)",
                    q["direction"] <= ld and q["magnitude"] <= lm))
    for sid in (3, 5):
        for comp in (False, True):
            r = at14.get((sid, comp))
            if r is None or "paper" not in r:
                continue
            e, p = r["edges_excluded"], r["paper"]
            out.append((f"S{sid}{'c' if comp else ''} 14 bit: edges excluded beats the paper (dir and mag)",
                        f"{e['mean_direction_error_deg']:.2f}° / {e['mean_magnitude_error_pct']:.2f} % vs "
                        f"{p['mean_direction_error_deg']:.2f}° / {p['mean_magnitude_error_pct']:.2f} %",
                        e["mean_direction_error_deg"] < p["mean_direction_error_deg"]
                        and e["mean_magnitude_error_pct"] < p["mean_magnitude_error_pct"]))
    for (sid, comp), r in sorted(at14.items(), key=lambda kv: (str(kv[0][0]), kv[0][1])):
        c = r.get("confidence")
        if c is None:
            continue
        cov = 100 * c["coverage_2sigma"]
        out.append((f"S{sid}{'c' if comp else ''} 14 bit: 2σ coverage in 90–98 %", f"{cov:.1f} %",
                    90.0 <= cov <= 98.0))
        if c.get("error_held_N") is not None:
            out.append((f"S{sid}{'c' if comp else ''} 14 bit: held samples carry a larger error",
                        f"{c['error_held_N']:.3f} N held ({100 * c['held_share']:.1f} % of samples) vs "
                        f"{c['error_other_N']:.3f} N other", c["error_held_N"] > c["error_other_N"]))
    ideal2 = [r for r in _rows(docs) if r["encoder_bits"] is None and r["scenario"] == 2]
    if ideal2:
        best = min(ideal2, key=lambda r: r["mean_direction_error_deg"])
        out.append(("ideal S2: best estimator ≤ 0.10° mean direction",
                    f"{best['estimator']} {best['mean_direction_error_deg']:.3f}°",
                    best["mean_direction_error_deg"] <= 0.10))
    if bench is not None:
        c = bench["cost_us"]
        a = c[AUTO]["control_step"]["p99"]
        others = ", ".join(f"{n} {v['control_step']['p99']:.1f}" for n, v in c.items() if n != AUTO)
        out.append(("ControlStep p99 ≤ 100 µs (bench estimator)", f"auto {a:.1f} µs; same run: {others} µs",
                    a <= 100.0))
    return out


def markdown(pts: list[tuple[str, str, bool | None]], argv: list[str] | None) -> str:
    from tools.markdown import commit, table

    args = " ".join(shlex.quote(x) for x in (sys.argv[1:] if argv is None else argv))
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    rows = [(p, m, "–" if ok is None else ("met" if ok else "**not met**")) for p, m, ok in pts]
    return (f"*`python -m tools.tune.acceptance {args}`, {when}, commit {commit()}*\n\n"
            + table(["point", "measured", ""], rows))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.tune.acceptance", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("reports", nargs="+", help="haptics report --json files")
    p.add_argument("--bench", help="a haptics bench estimator --json file")
    p.add_argument("--markdown", metavar="PATH[#BLOCK]")
    a = p.parse_args(argv)
    docs = [json.loads(Path(f).read_text()) for f in a.reports]
    bench = json.loads(Path(a.bench).read_text()) if a.bench else None
    pts = points(docs, bench)
    for name, measured, ok in pts:
        print(f"{'–' if ok is None else ('met' if ok else 'NOT MET'):8s} {name}: {measured}")
    if a.markdown:
        from tools.markdown import write

        print(f"wrote {write(a.markdown, markdown(pts, argv))}")
    return 0 if all(ok is not False for _, _, ok in pts) else 1


if __name__ == "__main__":
    sys.exit(main())
