"""Offline runner: the plant (truth) and the host's ControlStep, sample by sample, no bus.

The same ControlStep the daemon runs; only the shell differs. Each sample k:
measure θ, θ̇ → ControlStep → hold the brake command → integrate the plant over one period.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from estimator import mat3
from estimator.control_step import ControlStep, Measurement
from estimator.observers import make_observer
from estimator.params import PAPER, DeviceParams
from estimator.scenario import Scenario
from firmware_sim.operator import Operator
from firmware_sim.plant import Plant

ESTIMATORS = ("ndo", "ndo_best", "momentum")


@dataclass
class RunResult:
    scenario: Scenario
    estimator: str
    gain: float
    t: np.ndarray
    x: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    F_true: np.ndarray
    F_hat: np.ndarray
    tau_true: np.ndarray
    tau_hat: np.ndarray
    F_d: np.ndarray
    tau_cmd: np.ndarray
    wall_s: float

    @property
    def realtime_factor(self) -> float:
        return float(self.scenario.duration / self.wall_s)


def observer_for(scn: Scenario, estimator: str, params: DeviceParams):
    g = scn.observer
    if estimator == "ndo":
        return make_observer("ndo", g.ndo_gain, params.c_d)
    if estimator == "ndo_best":
        return make_observer("ndo", g.ndo_best_gain, params.c_d)
    if estimator == "momentum":
        return make_observer("momentum", g.momentum_gain, params.c_d)
    raise ValueError(f"unknown estimator {estimator!r}: expected one of {', '.join(ESTIMATORS)}")


def scenario_params(scn: Scenario, base: DeviceParams = PAPER) -> DeviceParams:
    return base if scn.gravity else base.without_gravity()


def run_scenario(
    scn: Scenario,
    estimator: str = "momentum",
    params: DeviceParams | None = None,
    progress: Callable[[int, int], None] | None = None,
    observer=None,
) -> RunResult:
    params = params or scenario_params(scn)
    obs = observer or observer_for(scn, estimator, params)
    dt = scn.dt
    n = int(round(scn.duration / dt))  # samples at t = 0, dt, …, duration − dt
    plant = Plant(params, scn.start, substeps=scn.plant_substeps)
    hand = scn.hand
    op = Operator(scn.force, hand.stiffness, hand.damping, hand.rest or scn.start)
    step = ControlStep(params, obs, dt=dt)

    keys = ("x", "theta", "theta_dot", "F_true", "F_hat", "tau_true", "tau_hat", "F_d", "tau_cmd")
    rows: list[tuple] = []
    append = rows.append
    theta, qd = plant.joint_state()
    state = step.initial_state(Measurement(0.0, theta, qd), scn.start)
    desired = scn.desired
    every = max(1, n // 100)
    wall0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        ps = plant.state
        theta, qd = plant.joint_state()
        F_d = desired(t)
        state, cmd, tel = step.step(state, Measurement(t, theta, qd), F_d)
        F_true = op.force(t, ps.x, ps.xdot)
        tau_true = mat3.solve(mat3.transpose(plant.jacobian), F_true)
        append((ps.x, theta, qd, F_true, tel.F_hat, tau_true, tel.tau_hat, F_d, cmd.tau))
        if k < n - 1:
            plant.step(dt, op, cmd.tau)
        if progress is not None and k % every == 0:
            progress(k, n)
    wall = time.perf_counter() - wall0
    if progress is not None:
        progress(n, n)
    arr = np.array(rows, dtype=float)  # (n, 9, 3)
    out = {key: arr[:, i, :] for i, key in enumerate(keys)}
    return RunResult(scn, estimator, obs.gain, np.arange(n) * dt, wall_s=wall, **out)
