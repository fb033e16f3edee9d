"""tools/report/known_edges.py: jkf told the edge times — the same filter until the change is visible,
then better than jkf, never better than the indistinguishability bound."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.jump_kf import JumpKF
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.offline import run_scenario, scenario_params
from tools.report.edge_bound import edge_bound
from tools.report.known_edges import KnownEdgeJKF, edge_samples, known_edge_run, means


@pytest.fixture(scope="module")
def s1_runs():
    scn = paper_scenarios()[1]
    sensing = Sensing("encoder_kalman", 14)
    params = scenario_params(scn)
    blind = JumpKF.steady(params.c_d, 14, scn.dt)
    blind.threshold = float("inf")  # the same filter, detecting nothing, told nothing
    return (scn, run_scenario(scn, "jkf", sensing=sensing), known_edge_run(scn, sensing),
            run_scenario(scn, "jkf", observer=blind, sensing=sensing))


def test_it_is_told_nothing_before_the_change_is_visible(s1_runs) -> None:
    scn, _, told, blind = s1_runs
    first = edge_samples(scn)[0]
    assert np.array_equal(told.F_hat[:first + 1], blind.F_hat[:first + 1])
    assert not np.allclose(told.F_hat[first + 1], blind.F_hat[first + 1])


def test_knowing_the_edges_beats_jkf_but_not_the_bound(s1_runs) -> None:
    _, jkf, told, _ = s1_runs
    known = means(told)[0]
    assert known < 0.85 * means(jkf)[0]
    assert known > edge_bound(told)["mean_direction_error_deg"]


def test_window_is_checked() -> None:
    with pytest.raises(ValueError, match="window"):
        KnownEdgeJKF(1e-3, 14, 1e-3, [100], window=0)


@pytest.mark.parametrize("arg, said", [("3,x", "comma-separated"), ("42", "no built-in scenario 42")])
def test_bad_scenarios_are_named(arg: str, said: str) -> None:
    from tools.cli import main

    with pytest.raises(SystemExit, match=said):
        main(["known-edges", "--scenarios", arg])


def test_the_first_informative_sample_is_the_one_after_the_edge() -> None:
    """Against the plant itself: the angles at an edge's sample are those of the world without the
    edge, the next sample's are not (so reporting from the sample after the edge uses no future)."""
    from firmware_sim.operator import Operator
    from firmware_sim.plant import Plant
    from tools.report.edge_bound import _frozen

    scn = paper_scenarios()[1]
    params = scenario_params(scn)
    e = edge_samples(scn)[0]
    rest = scn.hand.rest or scn.start
    real = Operator(scn.force, scn.hand.stiffness, scn.hand.damping, rest)
    twin = Operator(_frozen(scn.force, (e - 0.5) * scn.dt), scn.hand.stiffness, scn.hand.damping, rest)
    a, b = Plant(params, scn.start, substeps=scn.plant_substeps), Plant(params, scn.start,
                                                                         substeps=scn.plant_substeps)
    for _ in range(e):
        a.step(scn.dt, real)
        b.step(scn.dt, twin)
    assert a.joint_state()[0] == b.joint_state()[0]  # sample e: the edge is in no angle yet
    a.step(scn.dt, real)
    b.step(scn.dt, twin)
    assert a.joint_state()[0] != b.joint_state()[0]  # sample e + 1: it is
