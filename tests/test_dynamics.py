import math

import numpy as np
from conftest import random_reachable_poses

from estimator.dynamics import Dynamics
from estimator.kinematics import Kinematics
from estimator.params import PAPER, DeviceParams
from firmware_sim.operator import Operator
from firmware_sim.plant import Plant

P_GRAV = DeviceParams(gravity=(0.7, -1.2, 9.81))  # a tilted mount exercises every gravity term


def _xdot_fd(kin, x, qd, eps=1e-7):
    th = kin.ik(x)
    return (kin.fk(th + eps * qd, x) - kin.fk(th - eps * qd, x)) / (2 * eps)


def test_kinetic_energy_equals_sum_of_lumped_bodies(kin):
    p = PAPER
    dyn = Dynamics(p, kin)
    rng = np.random.default_rng(10)
    for x in random_reachable_poses(kin, 40, seed=10):
        qd = rng.normal(size=3)
        M = dyn.mass_matrix(x)
        xd = _xdot_fd(kin, x, qd)  # platform velocity without using J
        bodies = sum(0.5 * p.I_m * w**2 + 0.5 * (p.m_a * p.a**2 / 3) * w**2 + 0.5 * p.m_b * (p.a * w) ** 2
                     for w in qd)
        bodies += 0.5 * (3 * p.m_b + p.m_c) * xd @ xd
        assert math.isclose(0.5 * qd @ M @ qd, bodies, rel_tol=1e-6)


def test_mdot_equals_c_plus_c_transpose(kin):
    dyn = Dynamics(PAPER, kin)
    rng = np.random.default_rng(11)
    for x in random_reachable_poses(kin, 40, seed=11):
        qd = rng.normal(size=3)
        xd = np.linalg.inv(kin.jacobian(x)) @ qd
        eps = 1e-6
        Mdot = (dyn.mass_matrix(x + eps * xd) - dyn.mass_matrix(x - eps * xd)) / (2 * eps)
        C = dyn.coriolis_matrix(x, qd)
        assert np.allclose(Mdot, C + C.T, rtol=1e-4, atol=1e-6 * np.abs(Mdot).max())


def test_gravity_is_gradient_of_potential():
    p = P_GRAV
    kin = Kinematics(p)
    dyn = Dynamics(p, kin)
    g = np.array(p.gravity)
    k_arm = p.m_a / 2 + p.m_b  # arm masses: m_a at a/2, m_b at a

    def V(th, x0):
        x = kin.fk(th, x0)
        v = -p.m * g @ x
        for i, phi in enumerate(p.leg_angles):
            Rt = np.array([[math.cos(phi), -math.sin(phi), 0], [math.sin(phi), math.cos(phi), 0], [0, 0, 1]])
            arm = Rt @ np.array([p.r + p.a * math.cos(th[i]), p.s, p.a * math.sin(th[i])])
            v -= k_arm * g @ arm
        return v

    for x in random_reachable_poses(kin, 20, seed=12):
        th = kin.ik(x)
        eps = 1e-6
        Gfd = np.array([(V(th + eps * e, x) - V(th - eps * e, x)) / (2 * eps) for e in np.eye(3)])
        assert np.allclose(dyn.gravity_vector(x), Gfd, rtol=1e-5, atol=1e-8)


def test_paper_gravity_formula_for_z_gravity(kin):
    p = DeviceParams(gravity=(0.0, 0.0, 9.81))
    dyn = Dynamics(p)
    x = np.array([0.01, -0.02, 0.12])
    th = kin.ik(x)
    Jinv = np.linalg.inv(kin.jacobian(x))
    paper = -p.a * 9.81 * (p.m_a / 2 + p.m_b) * np.cos(th) - p.m * Jinv.T @ [0, 0, 9.81]
    assert np.allclose(dyn.gravity_vector(x), paper, rtol=1e-12)


def test_plant_obeys_the_joint_space_model():
    """θ̈ from finite differences of the task-space plant satisfies Mθ̈ + Cθ̇ + G = τ_b + J⁻ᵀF."""
    p = P_GRAV
    kin = Kinematics(p)
    dyn = Dynamics(p, kin)
    F = (0.4, -0.3, 1.1)
    tau_b = (-0.01, 0.02, 0.005)
    op = Operator(lambda t: F)
    h = 1e-5
    plant = Plant(p, (0.01, 0.02, 0.12), (0.2, -0.1, 0.15))
    _, qd0 = plant.joint_state()
    plant.step(h, op, tau_b)
    th1, qd1 = plant.joint_state()
    x1 = plant.state.x
    plant.step(h, op, tau_b)
    _, qd2 = plant.joint_state()
    qdd = (np.array(qd2) - np.array(qd0)) / (2 * h)
    terms = dyn.terms(th1, qd1, x1, kin.jacobian_flat(x1))
    M = np.reshape(terms.M, (3, 3))
    lhs = M @ qdd + np.array(terms.Cqd) + np.array(terms.G)
    rhs = np.array(tau_b) + np.reshape(terms.Jinv, (3, 3)).T @ F
    assert np.allclose(lhs, rhs, rtol=1e-4, atol=1e-4 * np.abs(rhs).max())


def test_energy_only_decreases_with_damping_and_no_input():
    plant = Plant(PAPER.without_gravity(), (0.0, 0.0, 0.11), (0.3, -0.2, 0.25))
    op = Operator(lambda t: (0.0, 0.0, 0.0))
    E = [plant.kinetic_energy()]
    for _ in range(300):
        plant.step(1e-3, op)
        E.append(plant.kinetic_energy())
    dE = np.diff(E)
    assert (dE < 0).all()
    assert E[-1] < 0.05 * E[0]


def test_energy_balance_with_input_and_brakes():
    """E(T) − E(0) = ∫ (F·ẋ + τ_b·θ̇ − c_d |θ̇|²) dt (gravity off)."""
    p = PAPER.without_gravity()
    plant = Plant(p, (0.0, 0.0, 0.11), substeps=4)
    op = Operator(lambda t: (0.5 * math.sin(7 * t), 0.3, -0.4 * math.cos(5 * t)))
    tau_b = (-0.002, 0.001, 0.0)
    dt = 1e-3
    E0 = plant.kinetic_energy()
    power = []
    for _ in range(400):
        _, qd = plant.joint_state()
        F = op.force(plant.state.t, plant.state.x, plant.state.xdot)
        power.append(np.dot(F, plant.state.xdot) + np.dot(tau_b, qd) - p.c_d * np.dot(qd, qd))
        plant.step(dt, op, tau_b)
    _, qd = plant.joint_state()
    F = op.force(plant.state.t, plant.state.x, plant.state.xdot)
    power.append(np.dot(F, plant.state.xdot) + np.dot(tau_b, qd) - p.c_d * np.dot(qd, qd))
    work = np.trapezoid(power, dx=dt)
    assert math.isclose(plant.kinetic_energy() - E0, work, rel_tol=2e-3, abs_tol=1e-7)
