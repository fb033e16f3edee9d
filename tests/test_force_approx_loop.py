"""The controller inside ControlStep, closed loop with the plant (S4-like desired and user forces)."""

from __future__ import annotations

import numpy as np

from estimator.control_step import ControlStep, Measurement
from estimator.force_approx import (
    STILL_EPS,
    ForceApproximation,
    compare_inputs,
    displayed_force,
    output_error_pct,
)
from estimator.observers import make_observer
from estimator.params import PAPER
from estimator.scenario import parse_scenarios
from estimator.scenes import ProfileScene
from firmware_sim.operator import Operator
from firmware_sim.plant import Plant

S4_LIKE = """
[[scenario]]
id = "s4-like"
name = "partially displayable desired force, varying user force"
duration = 1.0
force.x = [{ type = "sine", amplitude = 5.0, frequency = 3.5 }]
force.y = [{ type = "sine", amplitude = 5.0, frequency = 3.5, phase = 2.0943951023931953 }]
force.z = [{ type = "sine", amplitude = 10.0, frequency = 3.5, phase = 4.1887902047863905 }]
desired.x = [{ type = "sine", amplitude = 2.0, frequency = 0.5 }]
desired.y = [{ type = "sine", amplitude = 2.0, frequency = 0.5 }]
desired.z = [{ type = "sine", amplitude = 5.0, frequency = 0.5 }]
hand = { stiffness = 400.0, damping = 2.0 }
"""


def test_closed_loop_outputs_are_passive_and_match_compare_inputs():
    (scn,) = parse_scenarios(S4_LIKE)
    p = PAPER.without_gravity()
    ctrl = ForceApproximation(p)
    step = ControlStep(p, make_observer("momentum", 5000.0, p.c_d), controller=ctrl)
    plant = Plant(p, scn.start)
    op = Operator(scn.force, scn.hand.stiffness, scn.hand.damping, scn.start)
    scene = ProfileScene(scn.desired)
    theta, qd = plant.joint_state()
    st = step.initial_state(Measurement(0.0, theta, qd), scn.start)
    est, true, desired, braking = [], [], [], 0
    for k in range(int(round(scn.duration / scn.dt))):
        t = k * scn.dt
        ps = plant.state
        theta, qd = plant.joint_state()
        F_d = scn.desired(t)
        st, cmd, tel = step.step(st, Measurement(t, theta, qd), F_d)
        for ti, wi in zip(cmd.tau, qd, strict=True):
            assert abs(ti) <= p.brake_max_torque
            assert ti * wi <= 0.0 or abs(wi) <= STILL_EPS
        F_true = op.force(t, ps.x, ps.xdot)
        terms = step.dyn.terms(theta, qd, tel.x, step.kin.jacobian_flat(tel.x))
        fe, ft = compare_inputs(ctrl, scene, terms, t, tel.x, tel.F_hat, F_true, tel.tau_hat)
        # the sensorless branch of compare_inputs is exactly what ControlStep commanded
        np.testing.assert_allclose(fe, displayed_force(terms.J, cmd.tau), atol=1e-12)
        est.append(fe)
        true.append(ft)
        desired.append(F_d)
        braking += any(cmd.tau)
        plant.step(scn.dt, op, cmd.tau)
    est, true, desired = map(np.array, (est, true, desired))
    assert braking > 0.5 * len(est)  # the brakes actually render something
    # never worse than releasing the brakes, sample by sample
    assert np.all(np.linalg.norm(true - desired, axis=1) <= np.linalg.norm(desired, axis=1) + 1e-12)
    # with the moving joints the output does not depend on the user force (only still joints'
    # boxes use it), so under an ideal-torque plant the two branches agree closely
    assert output_error_pct(est, true) < 5.0
