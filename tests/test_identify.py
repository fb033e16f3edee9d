"""``haptics identify``: the lumped parameters of a mismatched emulated device from 10 s of
multisine hand motion through the bus (14-bit encoders), each within 3 % of the plant's truth; with
the identified device file the estimator does as well as with the true model; the standard errors
are what the formulas say; bad data is one line and nothing written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from estimator.device_file import load_device, plant_params, plant_spec
from estimator.metrics import table3
from estimator.params import PAPER
from estimator.scenario import load_scenario_file, paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.offline import run_scenario, scenario_params
from tools.cli import main
from tools.identify.record import record
from tools.identify.regress import fit

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "identify_multisine.toml"
MISMATCH = {"base": "paper", "inertia": "+15%", "damping": "-20%"}


@pytest.fixture(scope="module")
def scenarios():
    return {s.id: s for s in load_scenario_file(EXAMPLE)}


@pytest.fixture(scope="module")
def ident_log(tmp_path_factory, scenarios) -> Path:
    return record(scenarios["ident"], tmp_path_factory.mktemp("ident") / "ident.blf", 10_000)


def _truth(scn, gravity: bool):
    p = plant_params(PAPER if gravity else PAPER.without_gravity(), scn.plant)
    return {"I_a": p.I_a, "m": p.m, "c_d": p.c_d, "arm_moment": p.arm_gravity_moment}


def test_the_plant_s_parameters_within_3_percent_and_the_file_reproduces_them(tmp_path, ident_log,
                                                                               scenarios) -> None:
    out, js = tmp_path / "identified.toml", tmp_path / "fit.json"
    assert main(["identify", str(ident_log), "--out", str(out), "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    truth = _truth(scenarios["ident"], gravity=False)
    assert set(doc["parameters"]) == {"I_a", "m", "c_d"}  # gravity off: no arm moment
    for name, p in doc["parameters"].items():
        assert p["value"] == pytest.approx(truth[name], rel=0.03), name
        assert 0 < p["standard_error"] <= p["standard_error_hac"] < 0.01 * p["value"]
    assert doc["relative_residual"] < 0.01 and doc["samples"] > 9000
    # the device file gives those lumped values back (the lumped convention), the rest is the prior's
    dev = load_device(out).params
    assert dev.I_a == pytest.approx(doc["parameters"]["I_a"]["value"], rel=1e-12)
    assert dev.m == pytest.approx(doc["parameters"]["m"]["value"], rel=1e-12)
    assert dev.c_d == pytest.approx(doc["parameters"]["c_d"]["value"], rel=1e-12)
    assert (dev.m_b, dev.a, dev.brake_max_torque) == (PAPER.m_b, PAPER.a, PAPER.brake_max_torque)
    assert "Newey–West" in out.read_text() and "± " in out.read_text()


def test_gravity_on_adds_the_arm_moment(tmp_path, scenarios) -> None:
    log = record(scenarios["ident-gravity"], tmp_path / "g.blf", 10_000)
    js = tmp_path / "g.json"
    assert main(["identify", str(log), "--out", str(tmp_path / "g.toml"), "--gravity", "on",
                 "--json", str(js)]) == 0
    truth = _truth(scenarios["ident-gravity"], gravity=True)
    for name, p in json.loads(js.read_text())["parameters"].items():
        assert p["value"] == pytest.approx(truth[name], rel=0.03), name


@pytest.mark.parametrize("sid, estimator", [(1, "jkf"), (2, "jkf_brake")])
def test_the_identified_model_estimates_as_well_as_the_true_one(tmp_path, ident_log, sid, estimator) -> None:
    out = tmp_path / "identified.toml"
    assert main(["identify", str(ident_log), "--out", str(out)]) == 0
    ident = load_device(out).params
    scn = paper_scenarios()[sid].with_(plant=plant_spec(MISMATCH, "t"), duration=1.5)
    truth = plant_params(scenario_params(scn), scn.plant)
    sen = Sensing("encoder_kalman", 14)
    err = {}
    for name, host in (("paper", scenario_params(scn)), ("identified", scenario_params(scn, ident)),
                       ("matched", truth)):
        r = run_scenario(scn, estimator, params=host, sensing=sen)
        assert (r.plant == truth) and (name != "matched" or r.params == truth)
        err[name] = table3(r.t, r.F_true, r.F_hat)["mean_direction_error_deg"]
    assert abs(err["identified"] - err["matched"]) <= 0.1 * err["matched"], err
    assert abs(err["paper"] - err["matched"]) > abs(err["identified"] - err["matched"])  # it mattered


def test_the_standard_errors_are_the_spread_of_repeated_fits() -> None:
    """On a synthetic regression with known noise: white noise, the usual error is right; noise
    correlated over ~20 samples, it reads too small and the Newey–West one is right."""
    rng = np.random.default_rng(3)
    n, p_true = 4000, np.array([2.0, -1.0, 0.5])
    t = np.arange(n)
    A = np.stack([np.sin(0.013 * t), np.cos(0.021 * t) + 0.3, np.sin(0.007 * t + 1) * np.cos(0.03 * t)], 1)
    A3 = np.repeat(A, 3, axis=0)  # three equations per sample, like the joints
    kernel = np.ones(20) / np.sqrt(20)
    spread = {"white": [], "red": []}
    ses = {"white": [], "red": []}
    for _ in range(150):
        for kind in spread:
            e = rng.normal(0, 0.1, 3 * n + 19)
            noise = e[: 3 * n] if kind == "white" else np.convolve(e, kernel, "valid")[: 3 * n]
            f = fit(A3, A3 @ p_true + noise, 20 if kind == "red" else 1, ("a", "b", "c"))
            spread[kind].append(f.value)
            ses[kind].append((f.se, f.se_hac))
    for kind in spread:
        emp = np.std(spread[kind], axis=0)
        se, hac = np.mean([s for s, _ in ses[kind]], axis=0), np.mean([h for _, h in ses[kind]], axis=0)
        if kind == "white":
            np.testing.assert_allclose(se, emp, rtol=0.25)
        else:
            assert np.all(se < 0.6 * emp)  # the usual formula is fooled by the correlation
            np.testing.assert_allclose(hac, emp, rtol=0.35)


def test_bad_inputs_are_one_line_and_nothing_is_written(tmp_path, scenarios) -> None:
    no_truth = record(paper_scenarios()[1].with_(duration=1.0), tmp_path / "nt.blf", 1000, truth=False)
    still = record(paper_scenarios()[1].with_(duration=1.0, force=paper_scenarios()[1].desired),
                   tmp_path / "still.blf", 1000)
    (tmp_path / "junk.asc").write_text("not a log\n")
    cases = [([str(no_truth)], 1, "no TRUTH frames"), ([str(still)], 1, "hardly moves"),
             ([str(tmp_path / "junk.asc")], 1, "holds no CAN frames"),
             ([str(no_truth), "--cutoff", "900"], 1, "--cutoff")]
    for args, code, text in cases:
        out = tmp_path / "o.toml"
        p = subprocess.run([sys.executable, "-m", "tools.cli", "identify", *args, "--out", str(out)],
                           capture_output=True, text=True, cwd=ROOT)
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert p.returncode == code and len(lines) == 1 and text in lines[0], (args, p.stderr)
        assert not out.exists()
    assert main(["identify", str(no_truth), "--out", str(tmp_path / "o.txt")]) == 2
