"""Scenes (desired-force sources) and the surface mode in closed loop with the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.dynamics import Dynamics
from estimator.force_approx import (
    ForceApproximation,
    compare_inputs,
    displayed_force,
    scene_control,
    surface_weight,
)
from estimator.kinematics import Kinematics
from estimator.params import PAPER
from estimator.scenario import parse_scenarios
from estimator.scenes import ProfileScene, Sphere, Viscous, Wall
from firmware_sim.operator import Operator
from firmware_sim.plant import Plant

X0 = (0.0, 0.0, 0.110)
V0 = (0.0, 0.0, 0.0)
S4_LIKE = """
[[scenario]]
id = 4
name = "desired force like S4"
duration = 2.0
force.z = [{ type = "sine", amplitude = 10.0, frequency = 3.5 }]
desired.x = [{ type = "sine", amplitude = 2.0, frequency = 0.5 }]
desired.y = [{ type = "sine", amplitude = 2.0, frequency = 0.5 }]
desired.z = [{ type = "sine", amplitude = 5.0, frequency = 0.5 }]
"""


def test_wall_cancels_the_inward_push_only_in_contact():
    n = np.array([0.0, 0.6, 0.8])
    wall = Wall((0.0, 0.0, 0.1), tuple(n * 5.0))  # normal is normalised
    inside = tuple(np.array([0.0, 0.0, 0.1]) - 1e-3 * n)
    outside = tuple(np.array([0.0, 0.0, 0.1]) + 1e-3 * n)
    F = np.array([1.0, -2.0, -1.0])  # n·F = −2.0: pushes in
    F_d, S = wall(0.0, inside, V0, tuple(F))
    np.testing.assert_allclose(F_d, 2.0 * n, atol=1e-15)
    np.testing.assert_allclose(S, surface_weight(tuple(n), wall.normal_weight))
    # net normal force of user + desired is zero
    assert (F + np.array(F_d)) @ n == pytest.approx(0.0, abs=1e-15)
    assert wall(0.0, outside, V0, tuple(F)) == ((0.0, 0.0, 0.0), None)
    assert wall(0.0, inside, V0, tuple(-F)) == ((0.0, 0.0, 0.0), None)  # pulls away
    assert wall.distance(inside) == pytest.approx(-1e-3)


def test_wall_damping_brakes_inward_motion():
    wall = Wall((0.0, 0.0, 0.1), (0.0, 0.0, 1.0), damping=20.0)
    x = (0.0, 0.0, 0.099)
    F_d, _ = wall(0.0, x, (0.1, 0.0, -0.05), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(F_d, (0.0, 0.0, 1.0))  # 20 N·s/m · 0.05 m/s
    F_d, _ = wall(0.0, x, (0.1, 0.0, 0.05), (0.0, 0.0, 0.0))  # moving out: free
    assert F_d == (0.0, 0.0, 0.0)


def test_sphere_normals_and_contact():
    c = np.array([0.0, 0.01, 0.11])
    ball = Sphere(tuple(c), 0.02)
    cavity = Sphere(tuple(c), 0.02, inside=True)
    d = np.array([2.0, -1.0, 2.0]) / 3.0
    F_in = tuple(-3.0 * d + np.array([0.0, 0.0, 0.0]))  # towards the centre
    x_in = tuple(c + 0.019 * d)  # inside the ball
    F_d, _ = ball(0.0, x_in, V0, F_in)
    np.testing.assert_allclose(F_d, 3.0 * d, atol=1e-12)  # radial, cancels the push
    assert ball(0.0, tuple(c + 0.021 * d), V0, F_in)[0] == (0.0, 0.0, 0.0)  # no contact
    # cavity: the handle is pushed outwards against the shell from inside
    x_out = tuple(c + 0.0205 * d)
    F_d, _ = cavity(0.0, x_out, V0, tuple(3.0 * d))
    np.testing.assert_allclose(F_d, -3.0 * d, atol=1e-12)
    assert cavity(0.0, tuple(c + 0.019 * d), V0, tuple(3.0 * d))[0] == (0.0, 0.0, 0.0)
    n, dist = ball.normal_distance(x_in)
    np.testing.assert_allclose(n, d, atol=1e-12)
    assert dist == pytest.approx(-0.001)
    assert ball(0.0, tuple(c), V0, F_in)[0] == (0.0, 0.0, 0.0)  # centre: undefined normal


def test_viscous_and_profile_scenes():
    assert Viscous(3.0)(0.0, X0, (0.1, -0.2, 0.0), (9.0, 9.0, 9.0)) == (
        (-0.30000000000000004, 0.6000000000000001, -0.0), None)
    # the paper's S4 desired force as printed: 5 N in Z, 2 N in X and Y, 0.5 Hz
    (scn,) = parse_scenarios(S4_LIKE)
    scene = ProfileScene(scn.desired)
    for t in (0.0, 0.3, 1.7):
        F_d, S = scene(t, X0, V0, (0.0, 0.0, 0.0))
        assert F_d == pytest.approx(scn.desired(t)) and S is None
    ts = np.linspace(0, 2, 401)
    np.testing.assert_allclose([scene(t, X0, V0, V0)[0][2] for t in ts],
                               5.0 * np.sin(2 * np.pi * 0.5 * ts), atol=1e-12)
    peak = np.max(np.abs([scene(t, X0, V0, V0)[0] for t in ts]), axis=0)
    np.testing.assert_allclose(peak, (2.0, 2.0, 5.0), rtol=1e-3)


def test_bad_scene_parameters_are_rejected():
    with pytest.raises(ValueError, match="normal"):
        Wall((0.0, 0.0, 0.1), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="radius"):
        Sphere((0.0, 0.0, 0.1), -1.0)
    with pytest.raises(ValueError, match="damping"):
        Wall((0.0, 0.0, 0.1), (0.0, 0.0, 1.0), damping=-1.0)
    with pytest.raises(ValueError, match="viscous"):
        Viscous(math.nan)


def test_compare_inputs_same_force_same_output_and_differs_otherwise():
    kin = Kinematics(PAPER)
    dyn = Dynamics(PAPER, kin)
    x = (0.01, -0.01, 0.105)
    theta, J, _ = kin.evaluate(x)
    terms = dyn.terms(theta, (0.4, -0.3, 0.2), x, J)
    ctrl = ForceApproximation(PAPER)
    wall = Wall((0.0, 0.0, 0.11), (0.0, 0.0, 1.0))
    F = (0.5, 0.2, -2.0)
    a, b = compare_inputs(ctrl, wall, terms, 0.0, x, F, F)
    assert a == b
    a, b = compare_inputs(ctrl, wall, terms, 0.0, x, (0.5, 0.2, -2.5), F)
    assert a != b
    tau, F_d = scene_control(ctrl, wall, terms, 0.0, x, F)
    assert b == displayed_force(terms.J, tau) and F_d == pytest.approx((0.0, 0.0, 2.0))


def _run_wall(brakes: bool, damping: float = 0.0, steps: int = 200):
    """Hand pushes down-and-sideways onto a horizontal wall 5 mm below the start."""
    p = PAPER.without_gravity()
    dyn = Dynamics(p)
    ctrl = ForceApproximation(p)
    wall = Wall((0.0, 0.0, 0.105), (0.0, 0.0, 1.0), damping=damping)
    op = Operator(lambda t: (1.0, 0.0, -1.5), 0.0, 10.0)
    plant = Plant(p, X0)
    dist, net = [], []
    for k in range(steps):
        t = k * 1e-3
        theta, qd = plant.joint_state()
        x = plant.state.x
        F_user = op.force(t, x, plant.state.xdot)
        tau = (0.0, 0.0, 0.0)
        if brakes:
            terms = dyn.terms(theta, qd, x, plant.jacobian)
            tau, _ = scene_control(ctrl, wall, terms, t, x, F_user)
            if wall.distance(x) <= 0.0:
                net.append(F_user[2] + displayed_force(terms.J, tau)[2])
        plant.step(1e-3, op, tau)
        dist.append(wall.distance(plant.state.x))
    return np.array(dist), plant.state.x, np.array(net)


def test_surface_mode_slides_along_the_wall_without_pushing_through():
    free_dist, free_x, _ = _run_wall(brakes=False)
    dist, x, net = _run_wall(brakes=True)
    assert free_dist.min() < -0.01  # without brakes the hand goes 10 mm + through
    assert len(net) > 50 and np.abs(net).max() < 1e-3  # net normal force cancelled [N]
    assert dist.min() > -2.5e-3  # only the arrival momentum carries it in (hand damping)
    assert x[0] > 0.005  # it slides sideways along the wall
    d_dist, _, _ = _run_wall(brakes=True, damping=50.0)
    assert d_dist.min() > 0.5 * dist.min()  # normal damping halves the penetration
