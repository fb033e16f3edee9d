"""Brakes in the plant: stick–slip and passivity (energy is only ever dissipated by the brakes)."""

import math

import numpy as np

from estimator.dynamics import Dynamics
from estimator.kinematics import Kinematics
from estimator.params import PAPER
from firmware_sim.operator import Operator
from firmware_sim.plant import STUCK, Plant

P = PAPER.without_gravity()
X0 = (0.01, -0.005, 0.115)


def _holding_torque(F):
    """J⁻ᵀF: the joint torques a still device needs to resist a constant hand force F."""
    kin = Kinematics(P)
    return Dynamics(P, kin).force_to_torque(X0, F)


def test_still_joints_hold_up_to_the_brake_torque():
    F = np.array([0.3, -0.2, 0.5])
    tau = _holding_torque(F)
    u = tuple(float(v) for v in 1.2 * np.abs(tau))  # every brake can hold its share
    plant = Plant(P, X0)
    op = Operator(lambda t: tuple(F))
    for _ in range(200):
        plant.step_brakes(1e-3, op, u)
    assert plant.modes == (STUCK, STUCK, STUCK)
    assert np.allclose(plant.state.x, X0, atol=1e-12)
    # the brakes supply exactly −J⁻ᵀF
    assert np.allclose(plant.brake_torque, -tau, rtol=1e-9)


def test_joint_breaks_away_when_the_net_torque_exceeds_the_brake():
    F = np.array([0.3, -0.2, 0.5])
    tau = np.abs(_holding_torque(F))
    weak = int(np.argmin(tau))
    u = 1.2 * tau
    u[weak] = 0.5 * tau[weak]  # this brake cannot hold its share
    plant = Plant(P, X0)
    op = Operator(lambda t: tuple(F))
    for _ in range(100):
        plant.step_brakes(1e-3, op, tuple(u))
    _, qd = plant.joint_state()
    assert plant.modes[weak] != STUCK and abs(qd[weak]) > 1e-3
    assert np.linalg.norm(np.array(plant.state.x) - X0) > 1e-5


def test_brakes_only_dissipate():
    rng = np.random.default_rng(5)
    plant = Plant(P, (0.0, 0.0, 0.11), (0.05, -0.03, 0.02))
    op = Operator(lambda t: (0.8 * math.sin(9 * t), 0.6 * math.cos(5 * t), 0.9 * math.sin(3 * t + 1)),
                  stiffness=50.0, damping=0.5, rest=(0.0, 0.0, 0.11))
    dt = 1e-3
    u = (0.0, 0.0, 0.0)
    E0 = plant.kinetic_energy()
    work_in = 0.0
    brake_power = []
    for k in range(1500):
        if k % 50 == 0:
            u = tuple(rng.uniform(0, 0.02, size=3))
        ps = plant.state
        F0 = np.array(op.force(ps.t, ps.x, ps.xdot))
        v0 = np.array(ps.xdot)
        _, qd0 = plant.joint_state()
        plant.step_brakes(dt, op, u)
        F1 = np.array(op.force(plant.state.t, plant.state.x, plant.state.xdot))
        work_in += 0.5 * dt * (F0 @ v0 + F1 @ np.array(plant.state.xdot))
        _, qd1 = plant.joint_state()
        brake_power.append(np.dot(plant.brake_torque, qd0))
        work_in -= 0.5 * dt * P.c_d * (np.dot(qd0, qd0) + np.dot(qd1, qd1))
    assert (np.array(brake_power) <= 1e-12).all()  # τ_i θ̇_i ≤ 0 at every step
    gain = plant.kinetic_energy() - E0 - work_in  # energy the brakes (and stops) added
    assert gain <= 1e-6 * max(1.0, abs(work_in))
    assert gain < -1e-5  # and they did take energy out
