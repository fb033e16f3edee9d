"""``--markdown PATH[#BLOCK]``: tables for the docs, written whole or into a marked block in place."""

from __future__ import annotations

import re

import pytest

from tools.markdown import MarkdownTargetError, provenance, table, write


def test_a_table_has_a_header_a_rule_and_escaped_cells():
    t = table(["a", "b"], [[1, "x|y"], [2.5, ""]])
    assert t.splitlines() == ["| a | b |", "|---|---|", "| 1 | x\\|y |", "| 2.5 |  |"]


def test_provenance_names_the_command_the_date_and_the_commit():
    line = provenance(["report", "--scenarios", "1,2"])
    assert line.startswith("*`haptics report --scenarios 1,2`, ")
    assert re.search(r", \d{4}-\d\d-\d\d \d\d:\d\d UTC, commit (\w+(\+dirty)?|unknown)\*$", line), line


def test_a_block_is_replaced_in_place_and_the_rest_kept(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("# Title\nbefore\n<!-- t1 -->\nold table\n<!-- /t1 -->\nafter\n"
                   "<!-- t2 -->\n<!-- /t2 -->\n")
    write(f"{doc}#t1", "| new |")
    write(f"{doc}#t2", "second")
    assert doc.read_text() == ("# Title\nbefore\n<!-- t1 -->\n| new |\n<!-- /t1 -->\nafter\n"
                               "<!-- t2 -->\nsecond\n<!-- /t2 -->\n")
    write(f"{doc}#t1", "| newer |")  # again: idempotent on the markers
    assert doc.read_text().count("<!-- t1 -->") == 1 and "| newer |\n<!-- /t1 -->" in doc.read_text()


def test_a_whole_file_is_written_with_its_folder(tmp_path):
    out = write(str(tmp_path / "sub" / "t.md"), "x")
    assert out.read_text() == "x\n"


@pytest.mark.parametrize("files,target,match", [
    ({"d.md": "no markers\n"}, "d.md#t1", "has no block '<!-- t1 -->'"),
    ({"d.md": "<!-- /t1 -->\n<!-- t1 -->\n"}, "d.md#t1", "has no block"),
    ({}, "missing.md#t1", "cannot read"),
    ({"d.md": "<!-- a b -->"}, "d.md#a b", "block name"),
])
def test_a_bad_target_is_refused_and_nothing_written(tmp_path, files, target, match):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(MarkdownTargetError, match=match):
        write(str(tmp_path / target), "table")
    for name, text in files.items():
        assert (tmp_path / name).read_text() == text


def test_report_markdown_writes_the_rows_it_printed(tmp_path, capsys):
    import json

    from tools.cli import main

    doc = tmp_path / "doc.md"
    doc.write_text("intro\n<!-- s1 -->\n<!-- /s1 -->\nend\n")
    js = tmp_path / "r.json"
    assert main(["report", "--scenarios", "1", "--estimators", "momentum,ndo", "--quiet",
                 "--markdown", f"{doc}#s1", "--json", str(js)]) == 0
    rows = json.loads(js.read_text())["rows"]
    text = doc.read_text()
    assert text.startswith("intro\n<!-- s1 -->\n*`haptics report --scenarios 1")
    assert text.endswith("<!-- /s1 -->\nend\n")
    for r in rows:  # every row's numbers, as the JSON has them, and the paper's
        line = next(ln for ln in text.splitlines() if ln.startswith(f"| 1 | {r['estimator']} |"))
        assert f"{r['mean_direction_error_deg']:.2f} / {r['mean_magnitude_error_pct']:.2f}" in line
        paper = r["paper"]
        assert f"{paper['mean_direction_error_deg']:.2f} / {paper['mean_magnitude_error_pct']:.2f}" in line
    assert main(["report", "--scenarios", "1", "--estimators", "ndo", "--quiet",
                 "--markdown", f"{doc}#nope"]) == 2
    assert "has no block" in capsys.readouterr().err


def test_the_oracle_is_the_best_single_estimator_of_each_row_and_auto_is_measured_against_it():
    from tools.report.tables import oracles

    def row(sid, est, d, m, comp=False, bits=14):
        return {"scenario": sid, "estimator": est, "sensing": "encoder_kalman", "encoder_bits": bits,
                "compensated": comp, "mean_direction_error_deg": d, "mean_magnitude_error_pct": m}

    rows = [row(1, "jkf", 1.0, 3.0), row(1, "jkf_rate", 2.0, 1.0), row(1, "auto", 1.1, 2.0),
            row(5, "jkf", 4.0, 4.0, comp=True), row(5, "jkf", 1.0, 1.0), row(5, "auto", 0.5, 2.0)]
    by = {(o["scenario"], o["compensated"]): o for o in oracles(rows)}
    s1 = by[(1, False)]
    # chosen by direction; its own magnitude
    assert s1["estimator"] == "jkf" and s1["mean_magnitude_error_pct"] == 3.0
    assert abs(s1["ratio"]["direction"] - 1.1) < 1e-12 and abs(s1["ratio"]["magnitude"] - 2.0 / 3.0) < 1e-12
    assert by[(5, True)]["estimator"] == "jkf" and "auto" not in by[(5, True)]  # no auto row in that group
    assert by[(5, False)]["ratio"]["direction"] == 0.5  # auto may beat the oracle; auto is never the oracle
