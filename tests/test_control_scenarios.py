"""S3–S6: the controller and the brakes in the loop; acceptance numbers of the controller issue."""

import numpy as np
import pytest

from estimator.control_step import ControlStep, Measurement
from estimator.dynamics import JointTerms
from estimator.force_approx import ForceApproximation
from estimator.metrics import table3
from estimator.observers import MomentumObserver, StillJointGuard
from estimator.params import PAPER
from estimator.scenario import paper_scenarios
from firmware_sim.offline import OBSERVERS as ESTIMATORS  # the paper's observers, ideal sensing
from firmware_sim.offline import run_scenario

S = paper_scenarios()


@pytest.fixture(scope="module")
def runs():
    out = {}
    for sid in (3, 4, 5, 6):
        for est in ESTIMATORS:
            out[sid, est, False] = run_scenario(S[sid], est)
            if S[sid].hysteresis:
                out[sid, est, True] = run_scenario(S[sid], est, compensated=True)
    return out


def _m(r):
    return table3(r.t, r.F_true, r.F_hat)


def test_all_controlled_scenarios_stay_inside_and_brake(runs):
    for (sid, _, _), r in runs.items():
        assert np.isfinite(r.F_hat).all()
        assert abs(r.x[:, :2]).max() < 0.05 and 0.07 < r.x[:, 2].min() and r.x[:, 2].max() < 0.16
        # the brakes did work, and only ever against the motion: the torque of step k opposes the
        # rate at its end (a joint stopped within the step ends it still, held by its brake)
        assert np.abs(r.tau_brake).max() > 1e-3
        assert (r.tau_brake[:-1] * r.theta_dot[1:] <= 1e-12).all(), sid


def test_best_estimator_beats_the_paper_on_every_controlled_scenario(runs):
    for sid in (3, 4, 5, 6):
        best = min(_m(runs[sid, est, comp])["mean_direction_error_deg"]
                   for est in ESTIMATORS for comp in (False, True) if (sid, est, comp) in runs)
        assert best < S[sid].paper.mean_direction_error_deg, sid


def test_compensation_brings_s5_s6_magnitude_error_near_s3_s4(runs):
    for hyst, base in ((5, 3), (6, 4)):
        for est in ESTIMATORS:
            comp = _m(runs[hyst, est, True])["mean_magnitude_error_pct"]
            plain = _m(runs[hyst, est, False])["mean_magnitude_error_pct"]
            ref = _m(runs[base, est, False])["mean_magnitude_error_pct"]
            assert comp <= 1.5 * ref, (hyst, est, comp, ref)
            assert comp < plain  # and compensation is what did it


def test_estimate_and_true_input_give_the_same_output_while_all_joints_move(runs):
    r = runs[3, "momentum", False]
    moving = (np.abs(r.theta_dot) > 1e-2).all(axis=1)
    assert moving.mean() > 0.5
    assert np.allclose(r.F_disp[moving], r.F_disp_true[moving], atol=1e-9)


def test_force_sensor_baseline_runs_the_controller_on_the_true_force():
    r = run_scenario(S[4].with_(duration=1.0), "momentum", user_force="sensor")
    assert np.allclose(r.F_disp, r.F_disp_true)
    with pytest.raises(ValueError, match="force reading"):
        step = ControlStep(PAPER, MomentumObserver(100.0, PAPER.c_d), controller=ForceApproximation(PAPER),
                           user_force="sensor")
        th = (0.2, 0.2, 0.2)
        st = step.initial_state(Measurement(0.0, th, (0.0, 0.0, 0.0)))
        step.step(st, Measurement(0.001, th, (0.0, 0.0, 0.0)))


class _Fixed:
    """An inner observer whose estimate is a given constant: the guard's arithmetic in isolation."""

    name, gain = "fixed", 1.0

    def __init__(self, value):
        self.value = value
        self.fed = None

    def init(self, terms):
        return ()

    def step(self, state, terms, tau_a, dt):
        self.fed = tau_a
        return (), self.value


def _terms(qd):
    I9 = (1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0)
    return JointTerms(qd, I9, I9, I9, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3)


def test_still_joint_guard_extrapolates_and_clips_only_the_still_joint():
    inner = _Fixed((0.0, 0.0, 0.0))
    g = StillJointGuard(inner, eps=1e-3, window=2)
    st = g.init(_terms((1.0, 1.0, 1.0)))
    for k in range(6):  # joint 0 ramps 0.01 per sample while moving
        inner.value = (0.01 * k, 0.5, -0.2)
        st, out = g.step(st, _terms((1.0, 1.0, 1.0)), (-0.1, -0.1, -0.1), 1e-3)
    assert out == pytest.approx((0.05, 0.5, -0.2))
    inner.value = (0.0, 0.5, -0.2)  # joint 0 now stuck: the observer sees s = τ_in + λ ≈ 0
    st, out = g.step(st, _terms((0.0, 1.0, 1.0)), (0.2, -0.1, -0.1), 1e-3)
    assert inner.fed == (0.0, -0.1, -0.1)  # no brake torque is assumed on the stuck joint
    assert out == pytest.approx((0.06, 0.5, -0.2))  # extrapolated, inside [s − u, s + u]
    st, out = g.step(st, _terms((0.0, 1.0, 1.0)), (0.03, -0.1, -0.1), 1e-3)
    assert out[0] == pytest.approx(0.03)  # the extrapolation (0.07) clipped to s + u
    # brakes released: the guard changes nothing
    inner.value = (0.3, 0.2, 0.1)
    st, out = g.step(st, _terms((0.0, 0.0, 0.0)), (0.0, 0.0, 0.0), 1e-3)
    assert out == (0.3, 0.2, 0.1)
