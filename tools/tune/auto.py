"""Tuning and validation of ``auto`` (estimator/imm.py): ``python -m tools.tune.auto``.

Every run is the offline runner's (firmware_sim/offline.py ``run_scenario``: plant, operator, the
brake node's commanded brake, the encoder path, the scenario's scene), with a ``record`` hook that
logs auto's mode probabilities. The cases are tools/tune/cases.py's.

    python -m tools.tune.auto oracle --set val          # the three rules on a set (cached)
    python -m tools.tune.auto eval --set val --config "IMMConfig(leave=(1e-5, 1e-4, 1e-4))"
    python -m tools.tune.auto calib --set paper14        # F_hat_std coverage and held-sample error
    python -m tools.tune.auto table --results A.json --results B.json --markdown PATH#BLOCK
                                                         # the summary table of saved evaluations
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estimator.imm import AUTO_CONFIG, AutoIMM, IMMConfig
from estimator.kinematics import WorkspaceError
from estimator.metrics import confidence, table3
from firmware_sim.offline import run_scenario, scenario_params
from tools.tune.cases import Case, case_set

RULES3 = ("jkf", "jkf_rate", "jkf_brake")
CACHE = Path("/tmp/tune_auto2")


@dataclass
class CaseRun:
    t: np.ndarray
    F_true: np.ndarray
    F_hat: np.ndarray
    F_std: np.ndarray | None  # per-sample std of each F̂ component (estimators that say)
    held: np.ndarray | None  # per-sample joints taken as held (bool, 3)
    mu: np.ndarray | None  # per-sample mode probabilities (auto)
    theta_dot: np.ndarray  # true joint rates [rad/s]
    u: np.ndarray | None  # brake torque magnitudes the plant received [N·m]


def _auto(obs) -> AutoIMM | None:
    inner = getattr(obs, "inner", obs)
    return inner if isinstance(inner, AutoIMM) else None


def make_observer(case: Case, config: IMMConfig | None = None) -> AutoIMM:
    scn = case.scenario
    return AutoIMM(scenario_params(scn).c_d, 24 if case.bits is None else case.bits, scn.dt,
                   config=config or AUTO_CONFIG)


def run_case(case: Case, estimator: str, observer=None) -> CaseRun:
    """One case through the offline runner; for ``auto`` also its mode probabilities."""
    if estimator == "auto" and observer is None:
        observer = make_observer(case)
    auto = _auto(observer)
    mu: list = []

    def record(state, tel) -> None:
        inner = state.obs.inner if hasattr(state.obs, "inner") else state.obs
        mu.append(auto.probabilities(inner))

    res = run_scenario(case.scenario, estimator, observer=observer, compensated=case.compensated,
                       sensing=case.sensing, record=record if auto is not None else None)
    return CaseRun(res.t, res.F_true, res.F_hat, res.F_hat_std, res.held,
                   np.array(mu) if mu else None, res.theta_dot, res.u_brake)


def metrics(case: Case, run: CaseRun) -> dict:
    scn = case.scenario
    edges = scn.force.edges(scn.duration)
    a = table3(run.t, run.F_true, run.F_hat)
    e = table3(run.t, run.F_true, run.F_hat, edges, scn.edge_window)
    return {"dir": a["mean_direction_error_deg"], "mag": a["mean_magnitude_error_pct"],
            "dir_ex": e["mean_direction_error_deg"], "mag_ex": e["mean_magnitude_error_pct"]}


def oracle(cases: list[Case], set_name: str, quiet: bool = False) -> dict:
    """The three rules' metrics per case (cached in CACHE/oracle_<set>.json)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"oracle_{set_name}.json"
    doc = json.loads(path.read_text()) if path.exists() else {}
    for c in cases:
        if c.name in doc:
            continue
        row = {}
        for est in RULES3:
            try:
                row[est] = metrics(c, run_case(c, est))
            except WorkspaceError as err:
                row[est] = {"error": str(err)}
        doc[c.name] = row
        if not quiet:
            print(c.name, {k: (round(v["dir"], 2), round(v["mag"], 2)) if "dir" in v else "ws"
                           for k, v in row.items()}, flush=True)
        path.write_text(json.dumps(doc, indent=1))
    return doc


def evaluate(cases: list[Case], orc: dict, config: IMMConfig, quiet: bool = True) -> dict:
    """auto with ``config`` on every case against the oracle (the best rule per metric)."""
    rows = []
    for c in cases:
        o = {k: v for k, v in orc[c.name].items() if "error" not in v}
        if not o:
            continue
        try:
            m = metrics(c, run_case(c, "auto", make_observer(c, config)))
        except WorkspaceError:
            m = {"dir": math.inf, "mag": math.inf, "dir_ex": math.inf, "mag_ex": math.inf}
        best_d = min(v["dir"] for v in o.values())
        best_m = min(v["mag"] for v in o.values())
        rows.append({"case": c.name, **m, "oracle_dir": best_d, "oracle_mag": best_m,
                     "oracle_dir_ex": min(v["dir_ex"] for v in o.values()),
                     "oracle_mag_ex": min(v["mag_ex"] for v in o.values()),
                     "r_dir": m["dir"] / best_d, "r_mag": m["mag"] / best_m})
        if not quiet:
            print(f"{c.name:34s} {m['dir']:7.2f} {m['mag']:7.2f}  oracle {best_d:6.2f} {best_m:6.2f}  "
                  f"ratio {m['dir'] / best_d:5.3f} {m['mag'] / best_m:5.3f}", flush=True)
    rd = np.array([r["r_dir"] for r in rows])
    rm = np.array([r["r_mag"] for r in rows])
    summ = {"n": len(rows), "dir_gmean": float(np.exp(np.log(rd).mean())),
            "mag_gmean": float(np.exp(np.log(rm).mean())), "dir_max": float(rd.max()),
            "mag_max": float(rm.max()), "dir_p90": float(np.quantile(rd, 0.9)),
            "mag_p90": float(np.quantile(rm, 0.9)),
            "over_1.15_dir": int((rd > 1.15).sum()), "over_1.25_mag": int((rm > 1.25).sum())}
    return {"summary": summ, "rows": rows}


def calibration(run: CaseRun) -> dict:
    """How honest F_hat_std is on one run (estimator.metrics.confidence)."""
    return confidence(run.t, run.F_true, run.F_hat, run.F_std, run.held)


def _config(text: str) -> IMMConfig:
    return eval(text, {"IMMConfig": IMMConfig, "AUTO_CONFIG": AUTO_CONFIG, "inf": math.inf})  # noqa: S307


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.tune.auto", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("oracle", "eval", "list", "calib", "table"))
    p.add_argument("--set", default="val")
    p.add_argument("--config", action="append", help="IMMConfig(...) expressions (repeatable)")
    p.add_argument("--json", help="write the evaluation here")
    p.add_argument("--markdown", metavar="PATH[#BLOCK]",
                   help="write the evaluation's summary (one row per configuration) as a markdown table")
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--results", action="append", metavar="JSON",
                   help="table: an eval's --json output (repeatable; rows in the order given)")
    a = p.parse_args(argv)
    if a.what == "table":
        return _table(p, a, argv)
    cases = case_set(a.set)
    if a.what == "list":
        for c in cases:
            print(c.name, c.meta)
        return 0
    if a.what == "calib":
        rows = []
        for c in cases:
            try:
                run = run_case(c, "auto", make_observer(c, _config((a.config or ["IMMConfig()"])[0])))
            except WorkspaceError:
                continue
            row = {"case": c.name, **metrics(c, run), **calibration(run)}
            rows.append(row)
            print(f"{c.name:34s} {row['dir']:6.2f}° {row['mag']:6.2f} % cover {row['coverage_2sigma']:.3f} "
                  f"held {row.get('held_share')} err held/other {row.get('error_held_N')} / "
                  f"{row.get('error_other_N')} N", flush=True)
        if a.json:
            Path(a.json).write_text(json.dumps(rows, indent=1))
        return 0
    orc = oracle(cases, a.set, quiet=a.what != "oracle")
    if a.what == "oracle":
        return 0
    out = []
    for text in a.config or ["IMMConfig()"]:
        t0 = time.perf_counter()
        res = evaluate(cases, orc, _config(text), quiet=not a.verbose)
        res["config"] = text
        res["resolved"] = repr(_config(text))  # what a name like AUTO_CONFIG stood for in this run
        res["wall_s"] = time.perf_counter() - t0
        print(text, json.dumps({k: round(v, 3) for k, v in res["summary"].items()}), flush=True)
        out.append(res)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    if a.markdown:
        from tools.markdown import write

        print(f"wrote {write(a.markdown, markdown(out, a.set, argv))}")
    return 0


def _table(p: argparse.ArgumentParser, a: argparse.Namespace, argv: list[str] | None) -> int:
    """The summary table of saved evaluations (``eval --json``), without running them again."""
    if not a.results:
        p.error("table needs --results JSON (an eval's --json output), at least one")
    out = []
    for path in a.results:
        try:
            doc = json.loads(Path(path).read_text())
            rows = [r for r in doc if {"config", "summary"} <= r.keys()]
        except (OSError, ValueError, TypeError, AttributeError) as e:
            print(f"{path}: not an evaluation JSON of this tool ({e})", file=sys.stderr)
            return 2
        if not rows:
            print(f"{path}: no evaluation in it (expected the list an eval's --json writes)", file=sys.stderr)
            return 2
        out += rows
    text = markdown(out, a.set, argv)
    if a.markdown:
        from tools.markdown import write

        print(f"wrote {write(a.markdown, text)}")
    else:
        print(text)
    return 0


def markdown(results: list[dict], set_name: str, argv: list[str] | None) -> str:
    """One row per configuration: auto / oracle ratios over the set (geometric mean, 90th
    percentile, max) and how many cases exceed 1.15× (direction) and 1.25× (magnitude)."""
    import datetime as dt
    import shlex

    from tools.markdown import commit, table

    args = " ".join(shlex.quote(x) for x in (sys.argv[1:] if argv is None else argv))
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = ["configuration", "cases", "dir ratio gmean / p90 / max", "mag ratio gmean / p90 / max",
            "cases > 1.15× dir", "cases > 1.25× mag"]
    rows = []
    for r in results:
        m = r["summary"]
        rows.append([f"`{r['config']}`", m["n"],
                     f"{m['dir_gmean']:.3f} / {m['dir_p90']:.2f} / {m['dir_max']:.2f}",
                     f"{m['mag_gmean']:.3f} / {m['mag_p90']:.2f} / {m['mag_max']:.2f}",
                     m["over_1.15_dir"], m["over_1.25_mag"]])
    return (f"*`python -m tools.tune.auto {args}`, {when}, commit {commit()}; set {set_name!r}*\n\n"
            + table(head, rows))


if __name__ == "__main__":
    sys.exit(main())
