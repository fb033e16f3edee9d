"""``python -m tools.tune.auto table``: the summary table of saved evaluations, not run again."""

from __future__ import annotations

import json

from tools.tune.auto import main


def _eval(config: str, dg: float, n_over: int) -> dict:
    s = {"n": 69, "dir_gmean": dg, "mag_gmean": 0.95, "dir_max": 1.5, "mag_max": 1.6, "dir_p90": 1.1,
         "mag_p90": 1.2, "over_1.15_dir": n_over, "over_1.25_mag": 2}
    return {"config": config, "summary": s, "rows": []}


def test_table_writes_one_row_per_saved_configuration_in_order(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps([_eval("IMMConfig(temper=0.5)", 0.9123, 3)]))
    b.write_text(json.dumps([_eval("IMMConfig()", 1.25, 9), _eval("AUTO_CONFIG", 0.95, 4)]))
    out = tmp_path / "t.md"
    argv = ["table", "--set", "val", "--results", str(a), "--results", str(b), "--markdown", str(out)]
    assert main(argv) == 0
    lines = [ln for ln in out.read_text().splitlines() if ln.startswith("| `")]
    assert [ln.split("`")[1] for ln in lines] == ["IMMConfig(temper=0.5)", "IMMConfig()", "AUTO_CONFIG"]
    assert "0.912 / 1.10 / 1.50" in lines[0] and lines[1].rstrip(" |").endswith("9 | 2")
    assert "set 'val'" in out.read_text()


def test_table_refuses_what_is_not_an_evaluation(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"rows": []}))
    assert main(["table", "--results", str(bad)]) == 2
    assert "bad.json" in capsys.readouterr().err
    (tmp_path / "garbage.json").write_text("{not json")
    assert main(["table", "--results", str(tmp_path / "garbage.json")]) == 2
    assert main(["table", "--results", str(tmp_path / "missing.json")]) == 2
