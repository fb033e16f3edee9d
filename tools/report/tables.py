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
    return provenance(argv) + "\n\n" + table(head, out)
