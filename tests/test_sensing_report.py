"""``haptics report --sensing``: rows carry sensing and encoder_bits; all = side by side."""

from __future__ import annotations

import json

from tools.cli import main


def _report(tmp_path, *extra: str) -> dict:
    f = tmp_path / "s.toml"
    f.write_text('[[scenario]]\nid = "short"\nduration = 0.4\n'
                 'force.z = [{ type = "sine", amplitude = 0.5, frequency = 2.0 }]\n')
    out = tmp_path / "r.json"
    assert main(["report", "--scenario-file", str(f), "--json", str(out), "--quiet",
                 "--estimators", "ndo,momentum", *extra]) == 0
    return json.loads(out.read_text())


def test_default_rows_are_ideal_with_null_bits(tmp_path):
    doc = _report(tmp_path)
    assert [(r["sensing"], r["encoder_bits"]) for r in doc["rows"]] == [("ideal", None)] * 2
    assert doc["sensing"] == [{"sensing": "ideal", "encoder_bits": None}]


def test_encoder_kalman_rows(tmp_path, capsys):
    doc = _report(tmp_path, "--sensing", "encoder_kalman", "--encoder-bits", "12")
    rows = doc["rows"]
    assert [(r["sensing"], r["encoder_bits"]) for r in rows] == [("encoder_kalman", 12)] * 2
    assert doc["sensing"][0]["kalman_q"] > 0
    out = capsys.readouterr().out
    assert "12-bit encoders" in out and "no true θ̇" in out


def test_all_runs_ideal_and_each_resolution_side_by_side(tmp_path, capsys):
    doc = _report(tmp_path, "--sensing", "all", "--encoder-bits", "12,16")
    keys = [(r["sensing"], r["encoder_bits"], r["estimator"]) for r in doc["rows"]]
    assert keys == [("ideal", None, "ndo"), ("ideal", None, "momentum"),
                    ("encoder_kalman", 12, "ndo"), ("encoder_kalman", 12, "momentum"),
                    ("encoder_kalman", 16, "ndo"), ("encoder_kalman", 16, "momentum")]
    by = {(r["encoder_bits"], r["estimator"]): r for r in doc["rows"]}
    # coarser counts, larger error (momentum observer: the noise goes straight into F̂)
    assert by[(None, "momentum")]["mean_direction_error_deg"] < \
        by[(16, "momentum")]["mean_direction_error_deg"] < by[(12, "momentum")]["mean_direction_error_deg"]
    out = capsys.readouterr().out
    side = out[out.index("per sensing"):]
    assert "ideal" in side and "enc 12 bit" in side and "enc 16 bit" in side and "paper" in side
    line = next(ln for ln in side.splitlines() if ln.strip().startswith("short momentum"))
    r_ideal, r12 = by[(None, "momentum")], by[(12, "momentum")]
    assert f"{r_ideal['mean_direction_error_deg']:.2f}" in line
    assert f"{r12['mean_magnitude_error_pct']:.2f}" in line


def test_bad_encoder_bits_is_rejected(capsys):
    assert main(["report", "--scenarios", "1", "--sensing", "encoder_kalman", "--encoder-bits", "13",
                 "--quiet"]) == 2
    assert "--encoder-bits" in capsys.readouterr().err
