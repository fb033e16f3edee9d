import json
import socket
import subprocess
import sys
from pathlib import Path

import can
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_demo_runs_scenarios_through_the_bus_and_writes_everything(tmp_path):
    out = tmp_path / "demo"
    md = tmp_path / "demo.md"
    md.write_text("# the demo\n\n<!-- demo -->\nold\n<!-- /demo -->\n\nafter\n")
    p = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--out", str(out), "--scenarios", "1,3",
                        "--duration", "0.6", "--port", str(_free_port()), "--markdown", f"{md}#demo"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert str(out) in p.stdout and "1.46" in p.stdout  # its folder and the paper's value are printed
    doc = json.loads((out / "summary.json").read_text())
    # by default auto beside the paper-like ndo, on every scenario
    assert [(r["scenario"], r["estimator"]) for r in doc["rows"]] == [(1, "auto"), (1, "ndo"), (3, "auto"),
                                                                      (3, "ndo")]
    for r in doc["rows"]:
        tag = "" if r["estimator"] == "auto" else f"_{r['estimator']}"
        assert r["cycles"] == 600 and r["samples_with_truth"] >= 590
        assert 0 < r["mean_direction_error_deg"] < 20  # a working estimate, not noise
        assert (out / f"scenario_{r['scenario']}{tag}.png").stat().st_size > 10_000
        assert (out / f"telemetry_S{r['scenario']}{tag}.npz").exists()
    # --markdown: the block replaced by the demo's table (one line per row), the rest kept
    text = md.read_text()
    assert "old" not in text and text.endswith("after\n") and "haptics demo" in text
    assert sum(line.startswith(("| 1 | ", "| 3 | ")) for line in text.splitlines()) == 4
    frames = list(can.LogReader(str(out / "can.blf")))
    ids = {m.arbitration_id for m in frames}
    assert {0x100, 0x101, 0x10F} <= ids  # brake commands, encoder samples, TRUTH
    assert sum(m.arbitration_id == 0x101 for m in frames) >= 2400  # both scenarios' samples, twice


def test_demo_rejects_a_bad_markdown_target_before_running(tmp_path):
    p = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--markdown", f"{tmp_path / 'none.md'}#x"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "none.md" in p.stderr and "output folder" not in p.stdout


def test_demo_rejects_unknown_scenarios():
    p = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--scenarios", "9"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--scenarios" in p.stderr


@pytest.mark.parametrize("flag", ["--help"])
def test_demo_help_explains(flag):
    p = subprocess.run([sys.executable, "-m", "tools.cli", "demo", flag], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0 and "TRUTH" in p.stdout and "--observer" in p.stdout
