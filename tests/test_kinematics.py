import math

import numpy as np
import pytest
from conftest import random_reachable_poses

from estimator.kinematics import Kinematics, WorkspaceError
from estimator.params import HOME, PAPER


def test_home_pose_matches_independent_model(kin):
    # an independent implementation of the same geometry gives θ1/θ2/θ3 = 10.077/129.242/88.770°
    th = np.degrees(kin.ik(HOME))
    assert np.allclose(th, 10.077, atol=1e-3)
    assert np.linalg.cond(kin.jacobian(HOME)) == pytest.approx(1.73, abs=0.01)


def test_loop_closure_of_ik(kin):
    # rebuild the platform position from all nine leg angles through the loop equations
    p = PAPER
    for x in random_reachable_poses(kin, 30, seed=1):
        for i, phi in enumerate(p.leg_angles):
            st, t1, t2, t3 = __import__("estimator.kinematics", fromlist=["leg_angles"]).leg_angles(
                *x, i, kin.G)
            assert st == 0
            K = p.d + p.e + p.b * math.sin(t3)
            pu = p.a * math.cos(t1) + K * math.cos(t2) - p.c
            pv = p.b * math.cos(t3) - p.f
            pw = p.a * math.sin(t1) + K * math.sin(t2)
            R = np.array([[math.cos(phi), math.sin(phi), 0], [-math.sin(phi), math.cos(phi), 0], [0, 0, 1]])
            assert np.allclose(R.T @ (np.array([pu, pv, pw]) + [p.r, p.s, 0]), x, atol=1e-12)


def test_jacobian_matches_finite_differences_of_ik_and_fk(kin):
    poses = random_reachable_poses(kin, 120, seed=2)
    eps = 1e-7
    for x in poses:
        J = kin.jacobian(x)
        Jfd = np.column_stack([(kin.ik(x + eps * e) - kin.ik(x - eps * e)) / (2 * eps) for e in np.eye(3)])
        assert np.allclose(J, Jfd, rtol=1e-6, atol=1e-6 * np.abs(J).max())
        # J⁻¹ = ∂x/∂θ: finite differences of the Newton FK
        th = kin.ik(x)
        Jinv_fd = np.column_stack([(kin.fk(th + 1e-7 * e, x) - kin.fk(th - 1e-7 * e, x)) / 2e-7
                                   for e in np.eye(3)])
        assert np.allclose(np.linalg.inv(J), Jinv_fd, rtol=1e-5, atol=1e-9)


def test_jdot_xdot_matches_finite_differences(kin):
    rng = np.random.default_rng(3)
    for x in random_reachable_poses(kin, 50, seed=3):
        v = rng.normal(size=3) * 0.3
        eps = 1e-6
        hfd = (kin.jacobian(x + eps * v) - kin.jacobian(x - eps * v)) / (2 * eps) @ v
        assert np.allclose(kin.jdot_xdot(x, v), hfd, rtol=1e-5, atol=1e-6)


def test_fk_roundtrip_from_workspace_centre(kin):
    for x in random_reachable_poses(kin, 200, seed=4, margin=0.06):
        xr = kin.fk(kin.ik(x), HOME)
        assert np.allclose(xr, x, atol=1e-10)


def test_fk_raises_clear_error_outside_workspace(kin):
    with pytest.raises(WorkspaceError, match="FK"):
        kin.fk([math.radians(100)] * 3)
    with pytest.raises(WorkspaceError, match="outside the workspace"):
        kin.ik([0.0, 0.0, 0.5])


def test_singularity_measure_falls_towards_the_workspace_edge(kin):
    mu = [kin.singularity_measure([0.0, 0.0, z]) for z in (0.11, 0.15, 0.18)]
    assert 0 < mu[2] < mu[1] < mu[0] <= 1.0
    # walking out along +x, the pose is flagged as near-singular before it becomes unreachable
    k = Kinematics(PAPER)
    flagged = None
    for x in np.arange(0.0, 0.12, 0.0005):
        try:
            k.check_pose([x, 0.0, 0.11])
        except WorkspaceError as err:
            flagged = (x, str(err))
            break
    assert flagged is not None and "singularity" in flagged[1]
    k.ik([flagged[0], 0.0, 0.11])  # still reachable there
    assert k.singularity_measure([flagged[0], 0.0, 0.11]) < 0.05
