"""``haptics report``: run scenarios offline and print Table 3 beside the paper.

Sensing is ideal (true θ, θ̇ at 1 kHz, as in the paper). For every scenario × estimator
(``ndo`` paper-like gain, ``ndo_best``, ``momentum``) one row: mean / max direction error [deg]
and mean magnitude error [%] over all samples, plus the same with the samples right after a
force edge excluded (see ``estimator.metrics`` for the rules). The true force is the total force
of the hand on the handle (profile + hand impedance), what a handle force sensor would read.

Scenarios with a desired force (S3–S6) run the force-approximation controller on the observer's
estimate; ``controller_output_error_pct`` is 100·mean‖F_out(F̂) − F_out(F_in)‖ / mean‖F_out(F_in)‖,
the controller's output with the estimate vs with the true force on the same state. Scenarios with
brake hysteresis (S5, S6) get a second set of rows with the host's identified Preisach inverse
(``"compensated": true``); the others run the host's linear brake model, as the paper.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tqdm import tqdm

from estimator.force_approx import output_error_pct
from estimator.kinematics import WorkspaceError
from estimator.metrics import table3
from estimator.scenario import Scenario, ScenarioError, load_scenario_file, paper_scenarios
from tools.runner import ESTIMATORS, RunResult, identified_host_model, run_scenario, scenario_params

METRIC_KEYS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "report", help="run the paper's scenarios offline and print Table 3 beside the paper",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", metavar="LIST",
                   help="comma-separated built-in scenario ids, e.g. 1,2 (default: all built-in)")
    p.add_argument("--scenario-file", metavar="FILE.toml",
                   help="run the scenarios described in this TOML file instead of the built-in ones")
    p.add_argument("--estimators", metavar="LIST", default=",".join(ESTIMATORS),
                   help=f"comma-separated subset of {','.join(ESTIMATORS)} (default: all)")
    p.add_argument("--json", metavar="PATH", help="write the rows as JSON (the report contract)")
    p.add_argument("--plots", metavar="DIR", help="write one Fig. 4-style PNG per scenario here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def select_scenarios(args) -> list[Scenario]:
    if args.scenario_file:
        if args.scenarios:
            raise ScenarioError("use either --scenarios or --scenario-file, not both")
        return load_scenario_file(args.scenario_file)
    builtin = paper_scenarios()
    if not args.scenarios:
        return list(builtin.values())
    out = []
    for tok in args.scenarios.split(","):
        tok = tok.strip()
        try:
            sid = int(tok)
        except ValueError:
            raise ScenarioError(f"--scenarios: {tok!r} is not a scenario number") from None
        if sid not in builtin:
            raise ScenarioError(
                f"--scenarios: no built-in scenario {sid} (available: {', '.join(map(str, builtin))})")
        out.append(builtin[sid])
    return out


def row_for(res: RunResult) -> dict:
    scn = res.scenario
    edges = scn.force.edges(scn.duration)
    allm = table3(res.t, res.F_true, res.F_hat)
    exm = table3(res.t, res.F_true, res.F_hat, edges, scn.edge_window)
    row = {
        "scenario": scn.id,
        "estimator": res.estimator,
        "gain": res.gain,
        "sensing": "ideal",
        **{k: allm[k] for k in METRIC_KEYS},
        "samples": allm["samples"],
        "edges_excluded": {**{k: exm[k] for k in METRIC_KEYS}, "samples": exm["samples"],
                           "window_s": scn.edge_window, "edges": len(edges)},
        "realtime_factor": res.realtime_factor,
        "compensated": res.compensated,
    }
    if res.controlled:
        row["controller_output_error_pct"] = output_error_pct(res.F_disp, res.F_disp_true)
    if scn.paper is not None:
        row["paper"] = {k: getattr(scn.paper, k) for k in METRIC_KEYS}
    return row


def format_table(rows: list[dict]) -> str:
    head = (f"{'S':>3} {'estimator':<9} {'gain':>7} {'comp':>4} | {'mean dir°':>9} {'max dir°':>9} "
            f"{'mag %':>7} | {'paper':>6} {'':>6} {'':>6} | {'edges excl.':>11} {'':>7} | {'ctrl':>6}")
    sub = (f"{'':>3} {'':<9} {'':>7} {'':>4} | {'':>9} {'':>9} {'':>7} | {'mean°':>6} {'max°':>6} "
           f"{'mag%':>6} | {'mean dir°':>11} {'mag %':>7} | {'err %':>6}")
    lines = [head, sub, "-" * len(head)]
    for r in rows:
        p = r.get("paper")
        ps = (f"{p['mean_direction_error_deg']:6.2f} {p['max_direction_error_deg']:6.2f} "
              f"{p['mean_magnitude_error_pct']:6.2f}") if p else f"{'–':>6} {'–':>6} {'–':>6}"
        e = r["edges_excluded"]
        ce = r.get("controller_output_error_pct")
        cs = f"{ce:6.2f}" if ce is not None else f"{'–':>6}"
        lines.append(
            f"{str(r['scenario']):>3} {r['estimator']:<9} {r['gain']:7.3g} "
            f"{'yes' if r['compensated'] else '':>4} | "
            f"{r['mean_direction_error_deg']:9.2f} {r['max_direction_error_deg']:9.2f} "
            f"{r['mean_magnitude_error_pct']:7.2f} | {ps} | "
            f"{e['mean_direction_error_deg']:11.2f} {e['mean_magnitude_error_pct']:7.2f} | {cs}")
    return "\n".join(lines)


def run(args) -> int:
    try:
        scenarios = select_scenarios(args)
        estimators = [e.strip() for e in args.estimators.split(",") if e.strip()]
        bad = [e for e in estimators if e not in ESTIMATORS]
        if bad:
            raise ScenarioError(f"--estimators: unknown {bad[0]!r} (expected {', '.join(ESTIMATORS)})")
    except ScenarioError as err:
        print(f"haptics report: error: {err}", file=sys.stderr)
        return 2
    runs = [(scn, comp) for scn in scenarios for comp in ((False, True) if scn.hysteresis else (False,))]
    total = sum(int(round(scn.duration / scn.dt)) for scn, _ in runs) * len(estimators)
    bar = tqdm(total=total, unit="sample", unit_scale=True, disable=args.quiet, file=sys.stderr,
               desc="simulating")
    rows, results, sim_time = [], {}, 0.0
    wall0 = time.perf_counter()
    ident = None
    for scn, comp in runs:
        if comp and ident is None:
            bar.set_postfix_str("identifying the host's brake model")
            ident = identified_host_model(scenario_params(scn))[1]
        for est in estimators:
            bar.set_postfix_str(f"S{scn.id} {est}{' compensated' if comp else ''}")
            done = [0]

            def progress(k: int, n: int, done=done) -> None:
                bar.update(k - done[0])
                done[0] = k

            try:
                res = run_scenario(scn, est, progress=progress, compensated=comp)
            except WorkspaceError as err:
                bar.close()
                print(f"haptics report: scenario {scn.id} ({est}) failed: {err}", file=sys.stderr)
                return 1
            results.setdefault(scn.id, []).append(res)
            rows.append(row_for(res))
            sim_time += scn.duration
    wall_sim = time.perf_counter() - wall0
    bar.close()
    wall = wall_sim
    print(format_table(rows))
    print(f"\nsensing: ideal (true θ, θ̇ at 1 kHz); true force = hand force on the handle "
          f"(profile + hand impedance); simulated {sim_time:.1f} s in {wall:.1f} s "
          f"({sim_time / wall:.1f}× real time)")
    if ident is not None:
        print(f"host brake model (identified on the emulated brake, {ident['n']}×{ident['n']} grid): "
              f"validation RMS {ident['validation_rms_Nm'] * 1e3:.2f} mN·m "
              f"({ident['validation_rms_pct']:.2f} % of max), max {ident['validation_max_Nm'] * 1e3:.2f} "
              f"mN·m; drag {ident['drag_Nm'] * 1e3:.2f} mN·m; coil lag {ident['coil_tau_s'] * 1e3:.1f} ms")
    for scn in scenarios:
        if scn.hand.stiffness or scn.hand.damping:
            print(f"S{scn.id}: hand impedance {scn.hand.stiffness:g} N/m, {scn.hand.damping:g} N·s/m "
                  "to the start point keeps the motion inside the workspace")
    doc = {"rows": rows, "realtime_factor": sim_time / wall}
    if ident is not None:
        doc["hysteresis_identification"] = ident
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {path}")
    if args.plots:
        from tools.figures import plot_control_run, plot_observer_run

        out = Path(args.plots)
        out.mkdir(parents=True, exist_ok=True)
        for sid, res_list in results.items():
            if res_list[0].controlled:
                f = plot_control_run(res_list, out / f"scenario_{sid}.png")
            else:
                f = plot_observer_run(res_list, out / f"scenario_{sid}.png")
            print(f"wrote {f}")
        if any(s.hysteresis for s in scenarios):
            from tools.figures_hysteresis import plot_hysteresis_loop

            print(f"wrote {plot_hysteresis_loop(out / 'hysteresis_loop.png')}")
    return 0
