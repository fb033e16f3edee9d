import json
import os
import subprocess
import sys

import pytest

from tools.cli import main


def test_report_json_contract_and_plots(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["report", "--scenarios", "1", "--json", str(out), "--plots", str(tmp_path / "p"), "--quiet"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["realtime_factor"] > 0
    rows = doc["rows"]
    assert [r["estimator"] for r in rows] == ["auto", "ndo", "ndo_best", "momentum", "momentum_lead", "jkf",
                                              "jkf_rate", "jkf_brake"]  # auto, the default, first
    a = rows[0]  # auto says how sure it is: every sample's std of F̂, and a summary
    assert len(a["F_hat_std"]) == 3000 and all(len(s) == 3 and min(s) > 0 for s in a["F_hat_std"])
    assert 0.5 < a["confidence"]["coverage_2sigma"] <= 1.0 and "held" not in a  # free motion: no guard
    assert all("F_hat_std" not in r for r in rows[1:])
    for r in rows:
        assert r["scenario"] == 1 and r["gain"] > 0
        for k in ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct"):
            assert r[k] >= 0 and k in r["paper"] and k in r["edges_excluded"]
        assert r["edges_excluded"]["mean_direction_error_deg"] <= r["mean_direction_error_deg"]
        b = r["edge_bound"]  # ideal sensing: only each edge's own sample is unseen
        assert b["delays"] == [1] * 5 and b["mean_direction_error_deg"] <= r["mean_direction_error_deg"]
    assert (tmp_path / "p" / "scenario_1.png").stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "1.46" in text and "momentum" in text  # the paper's value is printed beside ours


def test_report_runs_a_user_scenario_file(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[[scenario]]\nid = "mine"\nduration = 0.3\n'
                 'force.z = [{ type = "sine", amplitude = 0.5, frequency = 2.0 }]\n')
    out = tmp_path / "r.json"
    assert main(["report", "--scenario-file", str(f), "--json", str(out), "--quiet",
                 "--estimators", "momentum"]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["scenario"] == "mine" and "paper" not in row


def test_bad_scenario_file_gives_one_clear_error_line(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[[scenario]]\nid = 1\nduration = 1.0\nforce.z = [{ type = "sine", amplitud = 1.0 }]\n')
    p = subprocess.run([sys.executable, "-m", "tools.cli", "report", "--scenario-file", str(f)],
                       capture_output=True, text=True)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "amplitud" in lines[0]


def test_unknown_builtin_scenario_is_rejected():
    assert main(["report", "--scenarios", "99", "--quiet"]) == 2


def test_bench_offline_writes_realtime_factor_and_compares_with_a_saved_run(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    quick = ["--duration", "0.3", "--estimators", "momentum,jkf", "--min-runs", "2", "--max-runs", "3"]
    assert main(["bench", "offline", "--json", str(a), *quick, "--scenario", "1"]) == 0
    doc = json.loads(a.read_text())
    assert doc["realtime_factor"] > 1.0  # loose: the targets are checked by the benchmark itself
    runs = doc["runs_by_estimator"]["jkf"]
    assert 2 <= runs["runs"] <= 3 and runs["min"] <= runs["median"] <= runs["max"]
    assert doc["realtime_factor"] == min(doc["realtime_factor_by_estimator"].values())
    assert doc["machine_ref_us"]["python"] > 0
    capsys.readouterr()
    assert main(["bench", "offline", "--json", str(b), *quick, "--scenario", "1", "--compare", str(a)]) == 0
    cmp = json.loads(b.read_text())["compare"]
    new, old = json.loads(b.read_text()), doc
    r = cmp["cases"]["free/jkf"]
    want = (new["realtime_factor_by_estimator"]["jkf"] * new["machine_ref_us"]["python"]) / (
        old["realtime_factor_by_estimator"]["jkf"] * old["machine_ref_us"]["python"])
    assert abs(r["ratio"] - want) < 1e-3 and "free/jkf" in capsys.readouterr().err
    for bad in (tmp_path / "missing.json", tmp_path / "a.json.txt"):
        bad.parent.mkdir(exist_ok=True)
        if bad.suffix == ".txt":
            bad.write_text('{"no": "reference"}')
        with pytest.raises(SystemExit, match="--compare"):  # before any run
            main(["bench", "offline", *quick, "--compare", str(bad)])


def test_bench_loop_writes_the_issue_schema(tmp_path):
    # a short real-time run: the schema and the counts, not the timing (the benchmark reports that)
    out = tmp_path / "loop.json"
    assert main(["bench", "loop", "--duration", "1.5", "--floor", "0.3", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["compute_us"]) >= {"p50", "p99", "max"} and set(doc["period_jitter_us"]) >= {"p50", "p99"}
    assert 0 < doc["compute_us"]["p50"] <= doc["compute_us"]["p99"] <= doc["compute_us"]["max"] + 1.0
    assert 0.0 <= doc["overrun_pct"] <= 100.0
    # ~1.5 s at 1 kHz; on a loaded machine the daemon's warm-up overlaps the emulator's start and the
    # frames it streamed meanwhile count as missed (seen: 1485 cycles + 969 missed)
    assert 700 <= doc["cycles"] + doc["missed_frames"] <= 3000
    assert doc["machine_floor"]["cycles"] > 100 and doc["chain_floor"]["cycles"] > 100
    assert isinstance(doc["targets_met"], bool) and isinstance(doc["chain_floor_meets_jitter_target"], bool)
    # where the two processes ran, and that the daemon's loop got what the placement asked for
    assert doc["placement"] in ("shared", "apart") and doc["chain_floor"]["placement"] == doc["placement"]
    if doc["placement"] == "shared":  # chosen only where SCHED_FIFO is permitted: the loop has it
        assert doc["rt"]["fifo"] and doc["rt_priority"] > 0 and doc["spin_s"] == 0.0
    else:  # the default fell back, and says why
        assert doc["placement_note"].startswith("placement apart, not shared")
    # the emulator's own release lateness, from its last status line (counts, not timing)
    late = doc["emulator_late_over_100us"]
    assert isinstance(late, int) and 0 <= doc["emulator_late_over_500us"] <= late
    # the hypervisor's share of each CPU meanwhile (None only without /proc/stat)
    assert doc["steal_pct"] is None or all(0.0 <= v <= 100.0 for v in doc["steal_pct"].values())
    # the other threads on the CPUs meanwhile: never this process (the daemon's) itself
    other = doc["other_threads"]
    if other is not None:  # None only without /proc schedstat
        assert all(t["pid"] != os.getpid() for t in other["threads"])
        assert other["cpu_ms_total"] >= sum(t["cpu_ms"] for t in other["threads"]) - 0.1


def test_bench_loop_placement_defaults_fall_back_loudly_and_explicit_requests_fail(monkeypatch):
    import argparse

    import pytest

    from driver import rt
    from tools.bench.loop import APART, SHARED, add_run_args, resolve_placement

    p = argparse.ArgumentParser()
    add_run_args(p)

    def resolve(*argv: str, cpu: int | None = 1):
        return resolve_placement(p.parse_args(list(argv)), cpu)

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(rt, "fifo_refusal", lambda prio: None)  # permitted
    assert resolve() == ("shared", SHARED, None)
    placement, chosen, _ = resolve("--sim-spin", "0.0005")
    assert placement == "shared" and chosen == {**SHARED, "sim_spin": 0.0005}  # the user's value wins
    assert resolve("--placement", "apart") == ("apart", APART, None)
    # the default falls back, naming why: nothing pinned, a polling daemon, no FIFO asked for
    for argv, cpu, why in ((), None, "no CPU to share"), (("--spin", "0.0009"), 1, "must block"), \
            (("--rt-priority", "0"), 1, "--rt-priority 0"):
        placement, chosen, note = resolve(*argv, cpu=cpu)
        assert placement == "apart" and why in note and chosen == {**APART, **{
            k: v for k, v in vars(p.parse_args(list(argv))).items() if k in APART and v is not None}}
    # asked for explicitly: a polling daemon would starve the emulator at FIFO, so it is refused
    with pytest.raises(SystemExit, match="must block"):
        resolve("--placement", "shared", "--spin", "0.0009")
    assert resolve("--placement", "shared", "--rt-priority", "0")[0] == "shared"  # allowed, warned
    with pytest.raises(SystemExit, match="--rt-priority must be 0..99"):
        resolve("--rt-priority", "150")
    with pytest.raises(SystemExit, match="--cpu 7: not one of this process's CPUs"):
        resolve(cpu=7)

    monkeypatch.setattr(rt, "fifo_refusal", lambda prio: "Operation not permitted")
    placement, chosen, note = resolve()
    assert (placement, chosen) == ("apart", APART) and "Operation not permitted" in note
    with pytest.raises(SystemExit, match="--placement shared: Operation not permitted"):
        resolve("--placement", "shared")


def test_bench_loop_places_the_children_as_each_placement_says(monkeypatch):
    from tools.bench.loop import children

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2})
    # apart, as before the option existed: off the loop's CPU, the emulator below the loop, the hub above
    assert children("apart", 2, 10) == {"sim_cpus": {0, 1}, "sim_prio": 9, "hub_cpus": {0, 1}, "hub_prio": 11}
    assert children("apart", 2, 0) == {"sim_cpus": {0, 1}, "sim_prio": 0, "hub_cpus": {0, 1}, "hub_prio": 0}
    assert children("apart", None, 1)["sim_cpus"] is None and children("apart", 2, 1)["sim_prio"] == 1
    # shared: on the loop's CPU, the spinning emulator never at FIFO
    assert children("shared", 2, 10) == {"sim_cpus": {2}, "sim_prio": 0, "hub_cpus": {2}, "hub_prio": 11}


def test_bench_loop_takes_the_emulators_last_status_line():
    from tools.bench.loop import emulator_lateness

    out = ("t=   1.000 s  k=1000  late>0.1ms=2 late>0.5ms=1 max=0.7ms\n"
           "t=   2.000 s  k=2000  late>0.1ms=5 late>0.5ms=1 max=0.9ms\n"
           "done: t=   2.500 s  k=2500  late>0.1ms=7 late>0.5ms=2 max=1.2ms\n")
    assert emulator_lateness(out) == (7, 2, 1.2)  # the totals of the whole run
    assert emulator_lateness("no status line") is None


def test_gains_refuses_a_bad_resolution(capsys):
    assert main(["gains", "--bits", "14,99"]) == 2
    assert "--bits" in capsys.readouterr().err


def test_a_failing_row_is_reported_and_the_other_rows_still_run(tmp_path, capsys):
    """A run that leaves the workspace fails its row only: the rest of the report is computed and
    written, the failure is said (stderr, the JSON's "failed", under the markdown table), exit 1."""
    scen = tmp_path / "s.toml"
    scen.write_text(
        '[[scenario]]\nid = "ok"\nduration = 0.2\nstart = [0.0, 0.0, 0.110]\n'
        'force.z = [{ type = "square", amplitude = 0.4, frequency = 1.0 }]\n\n'
        '[[scenario]]\nid = "away"\nduration = 1.0\nstart = [0.0, 0.0, 0.110]\n'
        'force.x = [{ type = "square", amplitude = 40.0, frequency = 0.5 }]\n')
    out, md = tmp_path / "r.json", tmp_path / "r.md"
    rc = main(["report", "--scenario-file", str(scen), "--estimators", "jkf", "--quiet",
               "--json", str(out), "--markdown", str(md)])
    err = capsys.readouterr().err
    assert rc == 1 and "Saway jkf failed" in err
    doc = json.loads(out.read_text())
    assert [r["scenario"] for r in doc["rows"]] == ["ok"]
    assert [(f["scenario"], f["estimator"]) for f in doc["failed"]] == [("away", "jkf")]
    text = md.read_text()
    assert "Failed: Saway jkf" in text and "\n| ok |" in text


def test_bench_app_writes_both_loops_and_the_round_trip(tmp_path):
    # a short paired run: the schema and the counts, not the timing (the benchmark reports that)
    out = tmp_path / "app.json"
    assert main(["bench", "app", "--pairs", "1", "--segment", "2.0", "--settle", "0.5", "--observer", "jkf",
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["observer"] == "jkf"
    for side in ("without_app", "with_app"):
        c = doc[side]["compute_us"]
        assert 0 < c["p50"] <= c["p99"] and doc[side]["period_jitter_us"]["p99"] >= 0
    assert doc["round_trip_ms"]["n"] > 100 and 0 < doc["round_trip_ms"]["p50"] <= doc["round_trip_ms"]["p99"]
    assert doc["compute_p99_growth_pct"] == pytest.approx(
        100 * (doc["with_app"]["compute_us"]["p99"] / doc["without_app"]["compute_us"]["p99"] - 1), rel=1e-6)
    assert isinstance(doc["targets_met"], bool) and "python" in doc["machine_ref_us"]
