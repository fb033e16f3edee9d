"""Model mismatch as data: a scenario's ``plant`` runs the truth on other parameters than the host's
model, offline and in the emulator; the report says so in its rows and measures what it costs."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from estimator.dynamics import model_tuple
from estimator.kalman import lsb
from estimator.params import PAPER
from estimator.scenario import parse_scenarios
from estimator.sensing import Sensing
from firmware_sim.emulator import Emulator
from firmware_sim.offline import plant_for, run_scenario
from tools.cli import main

# a step of hand force from rest: the first milliseconds are pure inertia (no speed yet, so no
# damping or Coriolis force), which the truth's masses alone decide
STEP = """
[[scenario]]
id = "step"
duration = 0.012
force.x = [{ type = "step", amplitude = 0.5, time = 0.0 }]
force.z = [{ type = "step", amplitude = -0.3, time = 0.0 }]
"""


def _scn(extra: str = ""):
    return parse_scenarios(STEP + extra, "t.toml")[0]


def test_the_truth_moves_on_the_plant_s_masses_and_the_host_keeps_its_own() -> None:
    heavy = _scn('plant = { inertia = "+20%" }\n')
    matched = run_scenario(_scn(), "momentum")
    mism = run_scenario(heavy, "momentum")
    assert mism.params == matched.params == PAPER.without_gravity()
    assert mism.plant.m == pytest.approx(1.2 * PAPER.m) and mism.plant.I_a == pytest.approx(1.2 * PAPER.I_a)
    # every inertia term scales by 1.2, so from rest x − x0 ≈ ½ a t² shrinks by 1/1.2 (damping and
    # Coriolis forces still below 1 % of the inertia's at 5 ms)
    k = 5
    d_matched = np.linalg.norm(matched.x[k] - matched.x[0])
    d_heavy = np.linalg.norm(mism.x[k] - mism.x[0])
    assert d_matched / d_heavy == pytest.approx(1.2, rel=0.01)
    # and the same truth as a host that knows the heavier device (it is the plant that changed)
    known = run_scenario(_scn(), "momentum", params=mism.plant)
    np.testing.assert_array_equal(known.x, mism.x)
    assert not np.allclose(known.F_hat, mism.F_hat, rtol=0, atol=1e-4)  # the wrong model estimates worse


def test_the_emulator_s_truth_is_the_plant() -> None:
    import can

    bus = can.Bus(interface="virtual", channel="plant-test")
    try:
        scn = _scn('plant = { inertia = "+15%", damping = { c_d = "-20%" } }\n')
        emu = Emulator(bus, scn)
        want = plant_for(scn, PAPER.without_gravity())
        assert emu.params == want and emu.plant.P == model_tuple(want)
        assert emu.plant.P[2] == pytest.approx(0.008)
    finally:
        bus.shutdown()


def test_encoder_offsets_the_host_knows_cancel() -> None:
    """Offsets of whole counts shift no count boundary: a host that subtracts them decodes what a
    device without them gives; an offset it does not know biases every angle by that much."""
    sen = Sensing("encoder_kalman", 14)
    off = tuple(n * lsb(14) for n in (7, -3, 12))
    scn = _scn()
    with_off = replace(PAPER.without_gravity(), encoder_offsets=off)
    plain = run_scenario(scn, "jkf", sensing=sen)
    known = run_scenario(scn, "jkf", params=with_off, sensing=sen)  # host and truth: the same offsets
    np.testing.assert_allclose(known.F_hat, plain.F_hat, rtol=0, atol=1e-9)
    unknown = run_scenario(scn, "jkf", params=PAPER.without_gravity(), plant_params=with_off, sensing=sen)
    np.testing.assert_array_equal(unknown.x, plain.x)  # the same motion ...
    assert not np.allclose(unknown.F_hat, plain.F_hat, rtol=0, atol=1e-6)  # ... seen at the wrong angles


SCENARIOS = """
[[scenario]]
id = "m"
duration = 0.3
force.z = [{ type = "square", amplitude = 0.4, frequency = 5.0 }]
plant = { inertia = "+20%" }

[[scenario]]
id = "d"
duration = 0.3
force.z = [{ type = "square", amplitude = 0.4, frequency = 5.0 }]
plant = { damping = { c_d = "-20%" } }
"""


def test_the_report_states_the_mismatch_and_what_it_costs(tmp_path, capsys) -> None:
    f = tmp_path / "mm.toml"
    f.write_text(SCENARIOS)
    doc = tmp_path / "doc.md"
    doc.write_text("x\n<!-- mismatch -->\n<!-- /mismatch -->\ny\n")
    out = tmp_path / "r.json"
    assert main(["report", "--scenario-file", str(f), "--estimators", "momentum", "--quiet",
                 "--json", str(out), "--markdown", f"{doc}#mismatch"]) == 0
    rows = {r["scenario"]: r for r in json.loads(out.read_text())["rows"]}
    assert set(rows) == {"m", "d"}  # the matched runs are measured, not listed
    m, d = rows["m"], rows["d"]
    assert m["plant_mismatch"]["model.m"]["relative_pct"] == pytest.approx(20.0)
    assert set(d["plant_mismatch"]) == {"damping.c_d"}
    # the matched model: the same device, the host given the truth's parameters, run independently
    from estimator.metrics import table3

    for r, scn in zip((m, d), parse_scenarios(SCENARIOS, "s.toml"), strict=True):
        truth = plant_for(scn, PAPER.without_gravity())
        base = run_scenario(scn, "momentum", params=truth, plant_params=truth)
        want = table3(base.t, base.F_true, base.F_hat)
        for k in ("mean_direction_error_deg", "mean_magnitude_error_pct"):
            assert r["matched_model"][k] == pytest.approx(want[k], rel=1e-12)
            assert r["loss"][k] == pytest.approx(r[k] - want[k], abs=1e-12)
    assert m["loss"]["mean_magnitude_error_pct"] > 0.1  # a wrong mass costs something
    text = doc.read_text()
    assert "| m | I_a +20 %, m +20 % | momentum |" in text and "| d | c_d -20 % | momentum |" in text
    assert "model mismatch" in capsys.readouterr().out
