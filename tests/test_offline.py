"""Offline scenario runs: accuracy of the plant integrator, workspace guard, acceptance numbers."""

import pytest

from estimator.kinematics import WorkspaceError
from estimator.metrics import table3
from estimator.scenario import Hand, paper_scenarios
from firmware_sim.offline import run_scenario

S = paper_scenarios()


def _metrics(scn, est):
    r = run_scenario(scn, est)
    return table3(r.t, r.F_true, r.F_hat)


@pytest.mark.parametrize("sid", [1, 2])
@pytest.mark.parametrize("est", ["ndo", "momentum"])
def test_halving_the_plant_step_changes_metrics_by_less_than_one_percent(sid, est):
    a = _metrics(S[sid], est)
    b = _metrics(S[sid].with_(plant_substeps=2), est)
    for k in ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct"):
        assert abs(a[k] - b[k]) <= 0.01 * abs(b[k]) + 1e-3, k


def test_s2_without_hand_impedance_leaves_the_workspace_loudly():
    with pytest.raises(WorkspaceError, match="workspace|singularity"):
        run_scenario(S[2].with_(hand=Hand()), "momentum")


def test_s2_with_hand_impedance_stays_inside():
    r = run_scenario(S[2], "momentum")
    assert abs(r.x[:, :2]).max() < 0.03 and 0.08 < r.x[:, 2].min() and r.x[:, 2].max() < 0.14


def test_acceptance_momentum_s2_and_paper_like_ndo():
    m = _metrics(S[2], "momentum")
    assert m["mean_direction_error_deg"] <= 3.0
    assert m["mean_magnitude_error_pct"] <= 2.0
    for sid in (1, 2):
        ndo = _metrics(S[sid], "ndo")
        paper = S[sid].paper
        for k in ("mean_direction_error_deg", "mean_magnitude_error_pct"):
            assert 0.5 <= ndo[k] / getattr(paper, k) <= 2.0, (sid, k)
