"""``haptics report``: run scenarios offline and print Table 3 beside the paper.

Sensing is ideal by default (true θ, θ̇ at 1 kHz, as in the paper). ``--sensing encoder_kalman``
gives the host only the encoder counts (``--encoder-bits``, staggered mounting offsets, the bus
path's quantiser and decode) and the Kalman velocity filter's θ̇; ``--sensing all`` runs ideal and
encoder sensing and prints them side by side. For every sensing × scenario × estimator
(``ndo`` paper-like gain, ``ndo_best``, ``momentum``; and the model-based joint-state
estimators ``jkf``, ``jkf_rate`` and ``jkf_brake`` of estimator/jump_kf.py, which use the encoder angles only)
one row: mean / max direction error [deg] and mean magnitude error [%] over all samples, plus
the same with the samples right after a force edge excluded (see ``estimator.metrics`` for the
rules). The true force is the total force of the hand on the handle (profile + hand
impedance), what a handle force sensor would read.

Scenarios with a desired force (S3–S6) run the force-approximation controller on the observer's
estimate; ``controller_output_error_pct`` is 100·mean‖F_out(F̂) − F_out(F_in)‖ / mean‖F_out(F_in)‖,
the controller's output with the estimate vs with the true force on the same state;
``rendering_gap_pct`` (JSON only, tools/report/rendering.py) is how far the force the brakes actually
displayed was from the controller's output on the TRUE state and user torque.
An estimator that says how sure it is (``auto``) adds, per row, ``F_hat_std`` and ``held`` (JSON:
every sample's std of each F̂ component [N] and the joints taken as held) and ``confidence``
(the share of samples × components whose true force lies within F̂ ± 2σ, the held share and
the error on held samples against the others; the text table's ``2σ %`` column).
``bound`` (JSON ``edge_bound``) is the indistinguishability bound of that run (tools/report/edge_bound.py):
the mean direction error no causal estimator can beat, from the samples after each force edge
during which the encoder counts equal those of the world without the edge. Scenarios with
brake hysteresis (S5, S6) get a second set of rows with the host's identified Preisach inverse
(``"compensated": true``); the others run the host's linear brake model, as the paper.

``--device FILE.toml`` is the host's model (a device file, estimator/device_file.py; default the
paper's device). A scenario with ``plant = { ... }`` runs the truth on other parameters: its rows
say so (``"plant_mismatch"``) and carry the matched-model run of the same device (the host given the
truth's parameters: ``"matched_model"``, and ``"loss"``; tools/report/mismatch.py); ``--markdown``
then writes the mismatch table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tqdm import tqdm

from estimator.device_file import Device, DeviceFileError, load_device, mismatch
from estimator.force_approx import output_error_pct
from estimator.kinematics import WorkspaceError
from estimator.metrics import confidence, table3
from estimator.scenario import Scenario, ScenarioError, load_scenario_file, paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.offline import ESTIMATORS, RunResult, identified_host_model, run_scenario, scenario_params
from tools.report import mismatch as mm
from tools.report.edge_bound import edge_bound
from tools.report.rendering import rendering_gap_pct
from tools.report.tables import format_oracles, format_side_by_side, format_table, markdown, oracles

METRIC_KEYS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")
SENSING_CHOICES = ("ideal", "encoder_kalman", "all")
ENCODER_BITS = (12, 14, 16, 24)  # 24: offline-only "noise-free" check (does not fit the wire)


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
    p.add_argument("--sensing", choices=SENSING_CHOICES, default="ideal",
                   help="ideal (true θ, θ̇), encoder_kalman (encoder counts + Kalman θ̇) or all "
                        "(both, side by side; default: ideal)")
    p.add_argument("--encoder-bits", metavar="LIST", default=None,
                   help="encoder resolution(s) [bits/rev] for encoder sensing, comma-separated from "
                        f"{','.join(map(str, ENCODER_BITS))} (default: the device's, 14)")
    p.add_argument("--device", metavar="FILE.toml",
                   help="the host's device file (default: the paper's device; `haptics device show`)")
    p.add_argument("--json", metavar="PATH", help="write the rows as JSON (the report contract)")
    p.add_argument("--markdown", metavar="PATH[#BLOCK]",
                   help="write the results as a markdown table (for the docs): a whole file, or the "
                        "block between '<!-- BLOCK -->' and '<!-- /BLOCK -->' of an existing file")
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


def select_sensing(args) -> list[Sensing]:
    kind = getattr(args, "sensing", "ideal")
    out = [Sensing()] if kind in ("ideal", "all") else []
    if kind == "ideal":
        return out
    bits = []
    given = getattr(args, "encoder_bits", None)
    for tok in str(given if given is not None else getattr(args, "device_bits", 14)).split(","):
        try:
            b = int(tok.strip())
        except ValueError:
            b = None
        allowed = dict.fromkeys((*ENCODER_BITS, getattr(args, "device_bits", 14)))
        if b not in allowed:
            raise ScenarioError(f"--encoder-bits: {tok.strip()!r} is not one of "
                                f"{', '.join(map(str, allowed))}")
        bits.append(b)
    return out + [Sensing("encoder_kalman", b) for b in dict.fromkeys(bits)]


def sensing_label(sensing: Sensing) -> str:
    return "ideal" if sensing.ideal else f"{sensing.kind} {sensing.encoder_bits} bit"


def sensing_doc(sensing: Sensing) -> dict:
    if sensing.ideal:
        return {"sensing": "ideal", "encoder_bits": None}
    return {"sensing": sensing.kind, "encoder_bits": sensing.encoder_bits,
            "kalman_q": sensing.q_effective, "process_noise": "continuous white-noise acceleration",
            "offsets_counts": list(sensing.offsets_counts)}


def row_for(res: RunResult) -> dict:
    scn = res.scenario
    edges = scn.force.edges(scn.duration)
    allm = table3(res.t, res.F_true, res.F_hat)
    exm = table3(res.t, res.F_true, res.F_hat, edges, scn.edge_window)
    row = {
        "scenario": scn.id,
        "estimator": res.estimator,
        "gain": res.gain,
        "sensing": res.sensing.kind,
        "encoder_bits": None if res.sensing.ideal else res.sensing.encoder_bits,
        **{k: allm[k] for k in METRIC_KEYS},
        "samples": allm["samples"],
        "edges_excluded": {**{k: exm[k] for k in METRIC_KEYS}, "samples": exm["samples"],
                           "window_s": scn.edge_window, "edges": len(edges)},
        "realtime_factor": res.realtime_factor,
        "compensated": res.compensated,
    }
    if res.controlled:
        row["controller_output_error_pct"] = output_error_pct(res.F_disp, res.F_disp_true)
        row["rendering_gap_pct"] = rendering_gap_pct(res)
    if scn.paper is not None:
        row["paper"] = {k: getattr(scn.paper, k) for k in METRIC_KEYS}
    row["edge_bound"] = edge_bound(res)
    row["plant_mismatch"] = mismatch(res.params, res.plant) if res.params is not None else {}
    if res.F_hat_std is not None:  # an estimator that says how sure it is (auto)
        row["confidence"] = confidence(res.t, res.F_true, res.F_hat, res.F_hat_std, res.held)
        # every cycle's: the std of each F̂ component [N] and the joints taken as held (0/1)
        row["F_hat_std"] = [[round(v, 7) for v in s] for s in res.F_hat_std.tolist()]
        if res.held is not None:
            row["held"] = res.held.astype(int).tolist()
    return row


def run(args) -> int:
    try:
        try:
            device = load_device(args.device) if getattr(args, "device", None) else Device()
        except DeviceFileError as err:
            raise ScenarioError(str(err)) from None
        args.device_bits = device.params.encoder_bits
        scenarios = select_scenarios(args)
        estimators = [e.strip() for e in args.estimators.split(",") if e.strip()]
        bad = [e for e in estimators if e not in ESTIMATORS]
        if bad:
            raise ScenarioError(f"--estimators: unknown {bad[0]!r} (expected {', '.join(ESTIMATORS)})")
        sensings = select_sensing(args)
        if args.markdown:
            from tools.markdown import MarkdownTargetError, check

            try:
                check(args.markdown)
            except MarkdownTargetError as err:
                raise ScenarioError(str(err)) from None
    except ScenarioError as err:
        print(f"haptics report: error: {err}", file=sys.stderr)
        return 2
    runs = [(scn, comp) for scn in scenarios for comp in ((False, True) if scn.hysteresis else (False,))]
    mismatched = any(mm.has_plant(scn) for scn in scenarios)
    # a mismatched scenario runs twice: the host on its own model, then on the truth's (matched)
    samples = sum(int(round(scn.duration / scn.dt)) * (2 if mm.has_plant(scn) else 1) for scn, _ in runs)
    total = samples * len(estimators) * len(sensings)
    bar = tqdm(total=total, unit="sample", unit_scale=True, disable=args.quiet, file=sys.stderr,
               desc="simulating")
    rows, results, sim_time = [], {}, 0.0
    failed: list[dict] = []
    wall0 = time.perf_counter()
    ident = None
    for sen in sensings:
        tag = "" if sen.ideal else f" {sen.kind} {sen.encoder_bits} bit"
        for scn, comp in runs:
            if comp and ident is None:
                bar.set_postfix_str("identifying the host's brake model")
                ident = identified_host_model(scenario_params(scn, device.params))[1]
            for est in estimators:
                bar.set_postfix_str(f"S{scn.id} {est}{' compensated' if comp else ''}{tag}")
                done = [0]

                def progress(k: int, n: int, done=done) -> None:
                    bar.update(k - done[0])
                    done[0] = k

                try:
                    res = run_scenario(scn, est, params=scenario_params(scn, device.params),
                                       progress=progress, compensated=comp, sensing=sen)
                    row = row_for(res)
                    if row["plant_mismatch"]:  # the same device, the host knowing it: what is lost
                        done[0] = 0
                        base = run_scenario(scn, est, params=res.plant, plant_params=res.plant,
                                            progress=progress, compensated=comp, sensing=sen)
                        mm.attach(row, row_for(base))
                        sim_time += scn.duration
                except (WorkspaceError, DeviceFileError) as err:
                    # one row's failure is reported (and makes the exit status 1), the others still run
                    what = f"S{scn.id}{' comp.' if comp else ''} {est}{tag}"
                    tqdm.write(f"haptics report: {what} failed: {err}", file=sys.stderr)
                    failed.append({"scenario": scn.id, "estimator": est, "compensated": comp,
                                   "sensing": sen.kind, "error": str(err), "what": what,
                                   "encoder_bits": None if sen.ideal else sen.encoder_bits})
                    bar.update(int(round(scn.duration / scn.dt)) * (2 if mm.has_plant(scn) else 1) - done[0])
                    continue
                sim_time += scn.duration
                results.setdefault((scn.id, sen), []).append(res)
                rows.append(row)
    wall_sim = time.perf_counter() - wall0
    bar.close()
    wall = wall_sim
    for i, sen in enumerate(sensings):
        if len(sensings) > 1:
            print(f"{'' if i == 0 else chr(10)}sensing: {sensing_label(sen)}")
        print(format_table([r for r in rows if (r["sensing"], r["encoder_bits"])
                            == (sen.kind, None if sen.ideal else sen.encoder_bits)]))
    if len(sensings) > 1:
        print("\nmean direction error [deg] and mean magnitude error [%] per sensing, and the paper's")
        print(format_side_by_side(rows, sensings))
    if mismatched:
        print("\nmodel mismatch (the truth's parameters ≠ the host's; matched: the same device with the "
              "host given the truth's parameters)")
        print(mm.format_text(rows))
    tail = (f"true force = hand force on the handle (profile + hand impedance); simulated "
            f"{sim_time:.1f} s in {wall:.1f} s ({sim_time / wall:.1f}× real time)")
    if [s.kind for s in sensings] == ["ideal"]:
        print(f"\nsensing: ideal (true θ, θ̇ at 1 kHz); {tail}")
    else:
        print()
        for sen in sensings:
            print("sensing: ideal (true θ, θ̇ at 1 kHz)" if sen.ideal else
                  f"sensing: {sen.kind} ({sen.encoder_bits}-bit encoders, staggered sub-count offsets, "
                  f"Kalman θ̇ with q = {sen.q_effective:g} rad²/s³; no true θ̇ on the host)")
        print(tail)
    if ident is not None:
        print(f"host brake model (identified on the emulated brake, {ident['n']}×{ident['n']} grid): "
              f"validation RMS {ident['validation_rms_Nm'] * 1e3:.2f} mN·m "
              f"({ident['validation_rms_pct']:.2f} % of max), max {ident['validation_max_Nm'] * 1e3:.2f} "
              f"mN·m; drag {ident['drag_Nm'] * 1e3:.2f} mN·m; coil lag {ident['coil_tau_s'] * 1e3:.1f} ms")
    for scn in scenarios:
        if scn.hand.stiffness or scn.hand.damping:
            print(f"S{scn.id}: hand impedance {scn.hand.stiffness:g} N/m, {scn.hand.damping:g} N·s/m "
                  "to the start point keeps the motion inside the workspace")
    orc = oracles(rows)
    if len({r["estimator"] for r in rows}) > 1:
        print("\n" + format_oracles(orc))
    for f in failed:
        print(f"\nfailed: {f['what']}: {f['error']}")
    doc = {"rows": rows, "realtime_factor": sim_time / wall,
           "sensing": [sensing_doc(sen) for sen in sensings], "oracle": orc, "failed": failed}
    if ident is not None:
        doc["hysteresis_identification"] = ident
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        from tools.atomic import write_text

        write_text(path, json.dumps(doc, indent=2) + "\n")  # whole or not at all
        print(f"wrote {path}")
    if args.markdown:
        from tools.markdown import MarkdownTargetError, write

        try:
            argv = getattr(args, "argv", None)
            text = mm.markdown(rows, argv) if mismatched else markdown(rows, sensings, argv)
            if failed:  # said under the table, never left out silently
                text += "\n\n" + "\n".join(f"Failed: {f['what']}: {f['error']}." for f in failed)
            print(f"wrote {write(args.markdown, text)}")
        except MarkdownTargetError as err:
            print(f"haptics report: error: {err}", file=sys.stderr)
            return 2
    if args.plots:
        from tools.report.figures import plot_control_run, plot_observer_run

        out = Path(args.plots)
        out.mkdir(parents=True, exist_ok=True)
        for (sid, sen), res_list in results.items():
            suffix = "" if sen.ideal else f"_{sen.kind}_{sen.encoder_bits}bit"
            name = f"scenario_{sid}{suffix}.png"
            if res_list[0].controlled:
                f = plot_control_run(res_list, out / name)
            else:
                f = plot_observer_run(res_list, out / name)
            print(f"wrote {f}")
        if any(s.hysteresis for s in scenarios):
            from tools.report.figures_hysteresis import plot_hysteresis_loop

            print(f"wrote {plot_hysteresis_loop(out / 'hysteresis_loop.png')}")
    return 1 if failed else 0
