"""ControlStep: the one cyclic computation shared by the offline runner, the daemon and HIL tests.

``step(state, measurement, F_d) -> (state, command, telemetry)`` is a pure function: it owns no
clock and no bus, and every input it depends on is in its arguments. Stages, in order:

1. velocity — ideal (the measurement carries θ̇, as in the paper) or a velocity filter;
2. kinematics — Newton FK warm-started from the previous pose, J(x);
3. model terms — M, C θ̇, G (``estimator.dynamics``);
4. observer — τ̂_in from (θ, θ̇, τ_a), F̂ = Jᵀ τ̂;
5. controller — brake torques for the desired force F_d (none: brakes released);
6. brake map — torque → coil current.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from . import mat3
from .dynamics import Dynamics
from .kinematics import Kinematics
from .observers import Observer
from .params import HOME, DeviceParams

ZERO3: mat3.Vec3 = (0.0, 0.0, 0.0)


class Measurement(NamedTuple):
    t: float  # sample time [s]
    theta: mat3.Vec3  # joint angles [rad]
    theta_dot: mat3.Vec3 | None = None  # joint rates [rad/s], ideal sensing only


class StepState(NamedTuple):
    x: mat3.Vec3  # last pose [m]
    xdot: mat3.Vec3  # last task velocity [m/s] (FK warm start x + ẋ dt)
    obs: tuple  # observer state
    tau_applied: mat3.Vec3  # brake torque the host commanded for the interval now ending [N·m]
    vel: tuple | None  # velocity-filter state
    t: float


class Command(NamedTuple):
    tau: mat3.Vec3  # signed brake torque the controller asks for [N·m]
    current: mat3.Vec3  # coil current setpoints [A]


class Telemetry(NamedTuple):
    t: float
    theta: mat3.Vec3
    theta_dot: mat3.Vec3
    x: mat3.Vec3
    tau_hat: mat3.Vec3  # estimated user joint torque [N·m]
    F_hat: mat3.Vec3  # estimated user force [N]
    F_d: mat3.Vec3  # desired force [N]
    tau_cmd: mat3.Vec3
    singularity: float


#: controller(terms, F_hat, F_d, tau_hat) -> signed brake torque
Controller = Callable[..., mat3.Vec3]
#: velocity filter: init(theta) -> state; step(state, theta, dt) -> (state, theta_dot)
BrakeMap = Callable[[mat3.Vec3], mat3.Vec3]


class ControlStep:
    """One 1 kHz cycle of the host: measurement → estimate → brake command."""

    def __init__(
        self,
        params: DeviceParams,
        observer: Observer,
        dt: float = 1e-3,
        velocity=None,
        controller: Controller | None = None,
        brake_map: BrakeMap | None = None,
    ) -> None:
        self.params = params
        self.kin = Kinematics(params)
        self.dyn = Dynamics(params, self.kin)
        self.observer = observer
        self.dt = float(dt)
        self.velocity = velocity
        self.controller = controller
        self.brake_map = brake_map

    def _rates(self, vel, meas: Measurement) -> tuple[tuple | None, mat3.Vec3]:
        if self.velocity is None:
            if meas.theta_dot is None:
                raise ValueError("ideal sensing needs θ̇ in the measurement (no velocity filter)")
            return None, meas.theta_dot
        return self.velocity.step(vel, meas.theta, self.dt)

    def initial_state(self, meas: Measurement, x_guess: mat3.Vec3 = HOME) -> StepState:
        x, J = self.kin.fk_flat(meas.theta, x_guess)
        vel = self.velocity.init(meas.theta) if self.velocity is not None else None
        qd = meas.theta_dot if self.velocity is None else ZERO3
        terms = self.dyn.terms(meas.theta, qd, x, J)
        xdot = mat3.matvec(terms.Jinv, qd)
        return StepState(x, xdot, self.observer.init(terms), ZERO3, vel, meas.t)

    def step(
        self, state: StepState, meas: Measurement, F_d: mat3.Vec3 = ZERO3
    ) -> tuple[StepState, Command, Telemetry]:
        vel, qd = self._rates(state.vel, meas)
        dt = meas.t - state.t
        xp, vp = state.x, state.xdot
        x, J = self.kin.fk_flat(meas.theta, (xp[0] + dt * vp[0], xp[1] + dt * vp[1], xp[2] + dt * vp[2]))
        terms = self.dyn.terms(meas.theta, qd, x, J)
        obs, tau_hat = self.observer.step(state.obs, terms, state.tau_applied, self.dt)
        F_hat = mat3.matTvec(J, tau_hat)
        if self.controller is None:
            tau_cmd = ZERO3
        else:
            tau_cmd = self.controller(terms, F_hat, F_d, tau_hat)
        current = self.brake_map(tau_cmd) if self.brake_map is not None else ZERO3
        sing = self.kin.singularity_flat(J, terms.Jinv)
        tel = Telemetry(meas.t, meas.theta, qd, x, tau_hat, F_hat, F_d, tau_cmd, sing)
        xdot = mat3.matvec(terms.Jinv, qd)
        return StepState(x, xdot, obs, tau_cmd, vel, meas.t), Command(tau_cmd, current), tel
