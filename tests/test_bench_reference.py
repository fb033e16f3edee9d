"""Every bench JSON carries the machine's speed and one cycle's stages; ``--markdown`` tables."""

from __future__ import annotations

import argparse
import json

from tools.bench import markdown_of
from tools.bench import run as bench_run
from tools.bench.reference import STAGE_ESTIMATOR, machine_ref_us, stages_us

STAGES = ("velocity_filter", "fk", "model", "estimator", "controller", "brake_map", "bus_io", "control_step",
          "control_step_python")


def fake(args) -> dict:  # a bench of the registry's shape, for the dispatcher below
    return {"answer": 42, "nested": {"x": 1.5, "list": [1, 2]}}


def test_machine_ref_times_both_fixed_workloads():
    ref = machine_ref_us(repeat=3)
    assert set(ref) == {"python", "numpy"} and all(v > 0.0 for v in ref.values())


def test_stages_cover_one_cycle_and_the_whole_step_costs_at_least_its_biggest_stage():
    st = stages_us(samples=200)
    assert st["estimator_name"] == STAGE_ESTIMATOR
    for key in STAGES:
        assert 0.0 < st[key]["p50"] <= st[key]["p99"]
    # the whole ControlStep does the estimator's and the controller's work, and more; the Python
    # stages do the same work with a dispatch per stage
    assert st["control_step"]["p50"] > max(st["estimator"]["p50"], st["controller"]["p50"])
    assert st["control_step_python"]["p50"] > st["control_step"]["p50"]


def test_every_bench_json_gets_the_reference_and_a_markdown_table(tmp_path, capsys):
    js, md = tmp_path / "b.json", tmp_path / "b.md"
    args = argparse.Namespace(bench_spec="test_bench_reference:fake", json=str(js), markdown=str(md),
                              argv=["bench", "fake"])
    assert bench_run(args) == 0
    doc = json.loads(js.read_text())
    assert doc["answer"] == 42 and set(doc["machine_ref_us"]) == {"python", "numpy"}
    assert set(STAGES) <= set(doc["stages_us"])
    text = md.read_text()
    assert text.startswith("*`haptics bench fake`")
    for key, value in (("answer", "42"), ("nested.x", "1.5"), ("nested.list.1", "2")):
        assert f"| {key} | {value} |" in text


def test_a_bench_table_says_the_steal_of_its_run():
    text = markdown_of("test_bench_reference:fake", {"steal_pct": 0.03}, ["bench", "fake"])
    assert "steal 0.03" in text.splitlines()[0]


def own_steal(args) -> dict:  # a bench that times its own stretch and says its steal
    return {"steal_pct": {"cpu0": 7.0}}


def test_every_bench_json_says_the_steal_over_the_bench(tmp_path, monkeypatch):
    from tools.bench import cpu_census

    # /proc/stat's counters before and after the bench: 400 ticks pass on cpu0, 3 of them stolen
    ticks = iter([{"cpu0": [100, 0, 50, 800, 0, 0, 0, 10]}, {"cpu0": [300, 0, 100, 947, 0, 0, 0, 13]}])
    monkeypatch.setattr(cpu_census, "cpu_ticks", lambda: next(ticks))
    js = tmp_path / "b.json"
    args = argparse.Namespace(bench_spec="test_bench_reference:fake", json=str(js), markdown=None,
                              argv=["bench", "fake"])
    assert bench_run(args) == 0
    assert json.loads(js.read_text())["steal_pct"] == {"cpu0": 0.75}  # 3 / 400
    ticks = iter([{"cpu0": [0] * 8}, {"cpu0": [1] * 8}])
    args.bench_spec = "test_bench_reference:own_steal"
    assert bench_run(args) == 0
    assert json.loads(js.read_text())["steal_pct"] == {"cpu0": 7.0}
