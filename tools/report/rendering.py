"""How well a controlled run rendered the desired force, against the best the brakes could have done.

A passive device cannot display every force: the closest displayable force depends on how the
joints move and on the user's torque. ``rendering_gap_pct(res)`` compares the force the brakes
actually displayed, Jᵀ τ_brake (the plant's own brake torques), with the force-approximation
controller's output computed from the TRUE state and user torque (θ, θ̇, τ_in from the
simulator), sample by sample:

    100 · mean‖Jᵀτ_brake − F_opt‖ / mean‖F_opt‖.

So it charges a run for everything between the ideal host and the brakes: the estimate, the rate
estimate that sets the admissible intervals, joints released in doubt, the brake's own response.
"""

from __future__ import annotations

import math

import numpy as np

from estimator.dynamics import Dynamics
from estimator.force_approx import ForceApproximation, displayed_force, output_error_pct
from estimator.kinematics import Kinematics
from firmware_sim.offline import RunResult, scenario_params


def best_and_displayed(res: RunResult) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) each: the controller's output on the true state and user torque, and the force the
    plant's brake torques displayed, Jᵀ τ_brake [N]."""
    params = scenario_params(res.scenario)
    kin = Kinematics(params)
    dyn = Dynamics(params, kin)
    ctrl = ForceApproximation(params, dt=res.scenario.dt)
    best = np.empty_like(res.F_d)
    shown = np.empty_like(res.F_d)
    for k in range(len(res.t)):
        x = tuple(res.x[k])
        J = kin.jacobian_flat(x)
        terms = dyn.terms(tuple(res.theta[k]), tuple(res.theta_dot[k]), x, J)
        tau = ctrl(terms, tuple(res.F_true[k]), tuple(res.F_d[k]), tuple(res.tau_true[k]))
        best[k] = displayed_force(J, tau)
        shown[k] = displayed_force(J, tuple(res.tau_brake[k]))
    return best, shown


def rendering_gap_pct(res: RunResult) -> float | None:
    """The module docstring's gap [%]; None for a run without a controller or any force to show."""
    if not res.controlled:
        return None
    best, shown = best_and_displayed(res)
    gap = output_error_pct(shown, best)
    return None if math.isnan(gap) else gap
