"""The data of one ControlStep cycle: its measurement, state, command and telemetry records.

Named tuples of floats (SI units), shared by ``estimator.control_step`` (which re-exports them) and
``estimator.compiled_cycle``; a module of their own so that neither imports the other's logic.
"""

from __future__ import annotations

from typing import NamedTuple

from . import mat3

ZERO3 = mat3.ZERO3


class Measurement(NamedTuple):
    t: float  # sample time [s]
    theta: mat3.Vec3  # joint angles [rad]
    theta_dot: mat3.Vec3 | None = None  # joint rates [rad/s], ideal sensing only
    force: mat3.Vec3 | None = None  # handle force-sensor reading [N] (simulator truth), optional


class StepState(NamedTuple):
    x: mat3.Vec3  # last pose [m]
    xdot: mat3.Vec3  # last task velocity [m/s] (FK warm start x + ẋ dt)
    obs: tuple  # observer state
    tau_applied: tuple  # brake torque the host commanded for the interval now ending [N·m]
    # (signed as the host expects it to act; magnitudes for an observer with brakes_in_model, and
    # for one that takes both (``observers.BothBrakeInputs``) the magnitudes then the signed
    # torques: 6 floats)
    vel: tuple | None  # velocity-filter state
    t: float
    brake: object = None  # brake-map state (hysteresis inverse)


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
    F_disp: mat3.Vec3 = ZERO3  # device force the command displays, Jᵀ τ_cmd [N]
    F_disp_alt: mat3.Vec3 | None = None  # the same with the other user-force input [N]
    #: std of each F̂ component [N], from an estimator that says (``observers.ForceConfidence``)
    F_hat_std: mat3.Vec3 | None = None
    #: joints the still-joint guard took as held this cycle (None: no controller, no guard)
    held: tuple[bool, bool, bool] | None = None
