"""The report's tables: plain text for the terminal, markdown for the docs."""

from __future__ import annotations

from estimator.sensing import Sensing
from tools.markdown import provenance, table


def format_table(rows: list[dict]) -> str:
    head = (f"{'S':>3} {'estimator':<9} {'gain':>7} {'comp':>4} | {'mean dir°':>9} {'max dir°':>9} "
            f"{'mag %':>7} | {'paper':>6} {'':>6} {'':>6} | {'edges excl.':>11} {'':>7} | {'ctrl':>6} "
            f"| {'bound':>6}")
    sub = (f"{'':>3} {'':<9} {'':>7} {'':>4} | {'':>9} {'':>9} {'':>7} | {'mean°':>6} {'max°':>6} "
           f"{'mag%':>6} | {'mean dir°':>11} {'mag %':>7} | {'err %':>6} | {'dir°':>6}")
    lines = [head, sub, "-" * len(head)]
    for r in rows:
        p = r.get("paper")
        ps = (f"{p['mean_direction_error_deg']:6.2f} {p['max_direction_error_deg']:6.2f} "
              f"{p['mean_magnitude_error_pct']:6.2f}") if p else f"{'–':>6} {'–':>6} {'–':>6}"
        e = r["edges_excluded"]
        ce = r.get("controller_output_error_pct")
        cs = f"{ce:6.2f}" if ce is not None else f"{'–':>6}"
        b = r.get("edge_bound")
        bs = f"{b['mean_direction_error_deg']:6.2f}" if b else f"{'–':>6}"
        lines.append(
            f"{str(r['scenario']):>3} {r['estimator']:<9} {r['gain']:7.3g} "
            f"{'yes' if r['compensated'] else '':>4} | "
            f"{r['mean_direction_error_deg']:9.2f} {r['max_direction_error_deg']:9.2f} "
            f"{r['mean_magnitude_error_pct']:7.2f} | {ps} | "
            f"{e['mean_direction_error_deg']:11.2f} {e['mean_magnitude_error_pct']:7.2f} | {cs} | {bs}")
    return "\n".join(lines)


def format_side_by_side(rows: list[dict], sensings: list[Sensing]) -> str:
    """One line per scenario × estimator (× compensated): mean dir° / mag % per sensing and paper."""
    keys = [(s.kind, None if s.ideal else s.encoder_bits) for s in sensings]
    names = [("ideal" if b is None else f"enc {b} bit") for _, b in keys]
    by = {(r["scenario"], r["estimator"], r["compensated"], r["sensing"], r["encoder_bits"]): r
          for r in rows}
    cases = list(dict.fromkeys((r["scenario"], r["estimator"], r["compensated"]) for r in rows))
    w = 15
    head = f"{'S':>3} {'estimator':<9} {'comp':>4} | " + " | ".join(f"{n:^{w}}" for n in names)
    head += f" | {'paper':^{w}}"
    sub = f"{'':>3} {'':<9} {'':>4} | " + " | ".join(f"{'dir°':>7} {'mag%':>7}" for _ in names + [""])
    lines = [head, sub, "-" * len(head)]
    for sid, est, comp in cases:
        cells, paper = [], None
        for kind, bits in keys:
            r = by.get((sid, est, comp, kind, bits))
            if r is None:
                cells.append(f"{'–':>7} {'–':>7}")
                continue
            paper = paper or r.get("paper")
            cells.append(f"{r['mean_direction_error_deg']:7.2f} {r['mean_magnitude_error_pct']:7.2f}")
        cells.append(f"{paper['mean_direction_error_deg']:7.2f} {paper['mean_magnitude_error_pct']:7.2f}"
                     if paper else f"{'–':>7} {'–':>7}")
        lines.append(f"{str(sid):>3} {est:<9} {'yes' if comp else '':>4} | " + " | ".join(cells))
    return "\n".join(lines)


#: the estimator the oracle is the yardstick for (the one configuration for every task)
UNDER_TEST = "auto"


def oracles(rows: list[dict]) -> list[dict]:
    """Per scenario × sensing × compensation: the best single estimator of that row (the lowest mean
    direction error, ``auto`` excluded) and its two means; beside it ``auto``'s, if it ran, and
    their ratios. The price of not knowing the regime is auto / oracle."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["sensing"], r["encoder_bits"], r["compensated"]), []).append(r)
    out = []
    for (sid, kind, bits, comp), rs in groups.items():
        singles = [r for r in rs if r["estimator"] != UNDER_TEST]
        if not singles:
            continue
        best = min(singles, key=lambda r: r["mean_direction_error_deg"])
        entry = {"scenario": sid, "sensing": kind, "encoder_bits": bits, "compensated": comp,
                 "estimator": best["estimator"],
                 "mean_direction_error_deg": best["mean_direction_error_deg"],
                 "mean_magnitude_error_pct": best["mean_magnitude_error_pct"]}
        auto = next((r for r in rs if r["estimator"] == UNDER_TEST), None)
        if auto is not None:
            entry[UNDER_TEST] = {k: auto[k] for k in ("mean_direction_error_deg", "mean_magnitude_error_pct")}
            if "edges_excluded" in auto:
                ex = auto["edges_excluded"]
                keys = ("mean_direction_error_deg", "mean_magnitude_error_pct")
                entry[UNDER_TEST]["edges_excluded"] = {k: ex[k] for k in keys}
            if "confidence" in auto:
                entry[UNDER_TEST]["confidence"] = auto["confidence"]
            entry["ratio"] = {
                "direction": auto["mean_direction_error_deg"] / max(best["mean_direction_error_deg"], 1e-12),
                "magnitude": auto["mean_magnitude_error_pct"] / max(best["mean_magnitude_error_pct"], 1e-12)}
        out.append(entry)
    return out


def format_oracles(orc: list[dict]) -> str:
    lines = ["the oracle per scenario (the best single estimator of the row) beside auto:"]
    for o in orc:
        sens = "ideal" if o["encoder_bits"] is None else f"{o['encoder_bits']} bit"
        tag = f"S{o['scenario']}{' comp.' if o['compensated'] else ''} {sens}"
        line = (f"  {tag:<18} oracle {o['estimator']:<9} {o['mean_direction_error_deg']:6.2f}° "
                f"{o['mean_magnitude_error_pct']:6.2f} %")
        if UNDER_TEST in o:
            a, q = o[UNDER_TEST], o["ratio"]
            line += (f" | {UNDER_TEST} {a['mean_direction_error_deg']:6.2f}° "
                     f"{a['mean_magnitude_error_pct']:6.2f} % "
                     f"(×{q['direction']:.2f} / ×{q['magnitude']:.2f})")
            c = a.get("confidence")
            if c is not None:
                line += f" 2σ {100 * c['coverage_2sigma']:.1f} %"
                if c.get("error_held_N") is not None:
                    line += f", err held/other {c['error_held_N']:.3f}/{c['error_other_N']:.3f} N"
        lines.append(line)
    return "\n".join(lines)


def _sensing_key(s: Sensing) -> tuple[str, int | None]:
    return s.kind, None if s.ideal else s.encoder_bits


def markdown(rows: list[dict], sensings: list[Sensing], argv: list[str] | None = None) -> str:
    """One line per scenario × estimator (× compensated): mean direction error ° / mean magnitude
    error % per sensing and the paper's (all samples); for a single sensing also the max direction
    error, the edges-excluded means, the bound and the controller's output error."""
    keys = [_sensing_key(s) for s in sensings]
    names = ["ideal" if b is None else f"{b} bit" for _, b in keys]
    by = {(r["scenario"], r["estimator"], r["compensated"], r["sensing"], r["encoder_bits"]): r for r in rows}
    cases = list(dict.fromkeys((r["scenario"], r["estimator"], r["compensated"]) for r in rows))
    single = len(keys) == 1
    head = ["S", "estimator"] + [f"{n}: dir ° / mag %" for n in names]
    if single:
        head += ["max dir °", "edges excl. dir ° / mag %", "bound dir °", "ctrl err %"]
    head.append("paper dir ° / mag %")
    out = []
    for sid, est, comp in cases:
        cells: list[object] = [f"{sid}{' comp.' if comp else ''}", est]
        paper, one = None, None
        for kind, bits in keys:
            r = by.get((sid, est, comp, kind, bits))
            if r is None:
                cells.append("–")
                continue
            one, paper = r, paper or r.get("paper")
            cells.append(f"{r['mean_direction_error_deg']:.2f} / {r['mean_magnitude_error_pct']:.2f}")
        if single:
            e = one["edges_excluded"] if one else None
            b = one.get("edge_bound") if one else None
            ce = one.get("controller_output_error_pct") if one else None
            cells.append(f"{one['max_direction_error_deg']:.1f}" if one else "–")
            cells.append(f"{e['mean_direction_error_deg']:.2f} / {e['mean_magnitude_error_pct']:.2f}"
                         if e else "–")
            cells.append(f"{b['mean_direction_error_deg']:.2f}" if b else "–")
            cells.append(f"{ce:.1f}" if ce is not None else "–")
        cells.append(f"{paper['mean_direction_error_deg']:.2f} / {paper['mean_magnitude_error_pct']:.2f}"
                     if paper else "–")
        out.append(cells)
    text = provenance(argv) + "\n\n" + table(head, out)
    orc = [o for o in oracles(rows) if UNDER_TEST in o]
    return text + ("\n\n" + markdown_oracles(orc) if orc else "")


def _cell(v: float | None, fmt: str = "{:.3f}") -> str:
    return "–" if v is None else fmt.format(v)


def markdown_oracles(orc: list[dict]) -> str:
    """auto beside the oracle (the best single estimator of the row): both means, the ratios, the
    edges-excluded means, and auto's confidence (2σ coverage, error on held samples vs the others)."""
    head = ["S", "sensing", "oracle", "oracle dir ° / mag %", "auto dir ° / mag %", "ratio dir / mag",
            "auto edges excl. dir ° / mag %", "2σ coverage %", "held share %", "error held / other N"]
    out = []
    for o in orc:
        a, q = o[UNDER_TEST], o["ratio"]
        c = a.get("confidence") or {}
        e = a.get("edges_excluded") or {"mean_direction_error_deg": float("nan"),
                                        "mean_magnitude_error_pct": float("nan")}
        cov = c.get("coverage_2sigma")
        hs = c.get("held_share")
        out.append([f"{o['scenario']}{' comp.' if o['compensated'] else ''}",
                    "ideal" if o["encoder_bits"] is None else f"{o['encoder_bits']} bit", o["estimator"],
                    f"{o['mean_direction_error_deg']:.2f} / {o['mean_magnitude_error_pct']:.2f}",
                    f"{a['mean_direction_error_deg']:.2f} / {a['mean_magnitude_error_pct']:.2f}",
                    f"{q['direction']:.2f} / {q['magnitude']:.2f}",
                    f"{e['mean_direction_error_deg']:.2f} / {e['mean_magnitude_error_pct']:.2f}",
                    _cell(None if cov is None else 100 * cov, "{:.1f}"),
                    _cell(None if hs is None else 100 * hs, "{:.1f}"),
                    f"{_cell(c.get('error_held_N'))} / {_cell(c.get('error_other_N'))}"])
    return table(head, out)
