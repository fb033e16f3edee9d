"""tools/report/rendering.py: the best displayable force and the rendering gap of a controlled run."""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear

from estimator.dynamics import Dynamics
from estimator.force_approx import STILL_EPS, admissible_box
from estimator.kinematics import Kinematics
from estimator.scenario import paper_scenarios
from firmware_sim.offline import run_scenario, scenario_params
from tools.report.rendering import best_and_displayed, rendering_gap_pct

S4 = paper_scenarios()[4].with_(duration=0.6)


def test_best_displayable_is_the_bounded_least_squares_on_the_true_state():
    """Oracle: scipy's bounded least squares in the admissible box of the true state."""
    res = run_scenario(S4, "momentum")
    best, shown = best_and_displayed(res)
    p = scenario_params(S4)
    kin = Kinematics(p)
    dyn = Dynamics(p, kin)
    for k in range(0, len(res.t), 37):
        x = tuple(res.x[k])
        J = np.array(kin.jacobian_flat(x)).reshape(3, 3)
        terms = dyn.terms(tuple(res.theta[k]), tuple(res.theta_dot[k]), x, tuple(J.ravel()))
        lo, hi = admissible_box(terms.theta_dot, terms.M, terms.Cqd, terms.G, tuple(res.tau_true[k]),
                                p.brake_max_torque, STILL_EPS, STILL_EPS / S4.dt)
        lo, hi = np.array(lo), np.array(hi)
        if np.any(hi - lo <= 0):
            continue
        tau = lsq_linear(J.T, res.F_d[k], bounds=(lo, hi), method="bvls", tol=1e-15).x
        np.testing.assert_allclose(best[k], J.T @ tau, atol=1e-8)
    # the displayed force is the plant's brake torques through Jᵀ
    k = len(res.t) // 2
    J = np.array(kin.jacobian_flat(tuple(res.x[k]))).reshape(3, 3)
    np.testing.assert_allclose(shown[k], J.T @ res.tau_brake[k], atol=1e-12)


def test_the_force_sensor_renders_closer_than_the_estimate_and_free_motion_has_no_gap():
    sensor = rendering_gap_pct(run_scenario(S4, "momentum", user_force="sensor"))
    sensorless = rendering_gap_pct(run_scenario(S4, "momentum"))
    assert 0.0 < sensor < sensorless  # measured 15.5 % against 22.1 % (1 s)
    assert rendering_gap_pct(run_scenario(paper_scenarios()[1].with_(duration=0.05), "momentum")) is None
