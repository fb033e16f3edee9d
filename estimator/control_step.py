"""ControlStep: the one cyclic computation shared by the offline runner, the daemon and HIL tests.

``step(state, measurement, F_d) -> (state, command, telemetry)`` is a pure function: it owns no
clock and no bus, and every input it depends on is in its arguments. Stages, in order:

1. velocity — ideal (the measurement carries θ̇, as in the paper), a velocity filter, or — with a
   joint-state estimator as the observer (``observers.JointStateEstimator``, e.g. the augmented
   Kalman filter) — that estimator's previous rate; it then updates θ̇ itself in stage 4;
2. kinematics — Newton FK warm-started from the previous pose, J(x);
3. model terms — M, C θ̇, G (``estimator.dynamics``);
4. observer — τ̂_in from (θ, θ̇, τ_a), F̂ = Jᵀ τ̂; τ_a is the brake torque the host commanded
   for the interval that just ended (what it believes was applied);
5. scene and controller — the desired force F_d (from the ``F_d`` argument, or a scene
   ``scene(t, x, ẋ, F_user) -> Target(F_d, S)``) and the force-approximation brake torques; the
   user force is the observer's estimate (sensorless) or, with ``user_force="sensor"``, the
   handle force-sensor reading carried by the measurement (the paper's baseline). When the
   measurement carries a force reading, the controller is also run with the *other* input on the
   same state, so the cost of replacing the sensor by the estimate is in the telemetry. A
   joint-state estimator that says which joints' direction it is not sure of
   (``observers.DirectionDoubt``, ``jkf_brake``) has those brakes released, for both inputs (a
   :class:`ReleasingController` re-optimises the others, any other controller, e.g. a user's own
   function, gets those joints zeroed);
6. brake map — torque magnitudes → coil currents (linear, or a stateful hysteresis inverse).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

from . import mat3
from .compiled_cycle import CompiledCycle, CompiledState
from .compiled_cycle import _expected as expected_torque
from .dynamics import Dynamics
from .force_approx import STILL_EPS
from .kinematics import Kinematics, WorkspaceError
from .observers import (
    BothBrakeInputs,
    BrakeAwareEstimator,
    DirectionDoubt,
    ForceConfidence,
    JointStateEstimator,
    Observer,
    StillJointGuard,
)
from .params import HOME, DeviceParams
from .step_types import Command, Measurement, StepState, Telemetry

__all__ = ["Command", "ControlStep", "Measurement", "StepState", "Telemetry"]

ZERO3 = mat3.ZERO3


#: controller(terms, F_user, F_d, tau_user, S) -> signed brake torque (estimator.force_approx)
Controller = Callable[..., mat3.Vec3]
#: scene(t, x, ẋ, F_user) -> (F_d, S) (estimator.scenes)
Scene = Callable[..., tuple]
USER_FORCE = ("observer", "sensor")


@runtime_checkable
class ReleasingController(Protocol):
    """A controller that can hold given joints at zero torque and re-optimise the others
    (``ForceApproximation``); any other controller gets those joints' torque zeroed afterwards."""

    releases_joints: bool

    def __call__(self, terms, F_user: mat3.Vec3, F_d: mat3.Vec3, tau_user: mat3.Vec3, S=None, *,
                 free: tuple[bool, bool, bool] | None = None) -> mat3.Vec3: ...


class VelocityFilter(Protocol):
    """θ̇ from the encoder angles (``estimator.kalman.KalmanVelocity``)."""

    def init(self, theta: mat3.Vec3) -> tuple: ...

    def step(self, state: tuple, theta: mat3.Vec3, dt: float) -> tuple[tuple, mat3.Vec3]: ...


class BrakeMap(Protocol):
    """Brake torque magnitudes → coil currents, and the torque the host's brake model then expects
    (``estimator.hysteresis``: linear, or a stateful hysteresis inverse)."""

    def init(self) -> object: ...

    def step(self, state: object, magnitudes: mat3.Vec3) -> tuple[object, mat3.Vec3]: ...

    def torque(self, state: object) -> mat3.Vec3: ...


class ControlStep:
    """One 1 kHz cycle of the host: measurement → estimate → brake command."""

    def __init__(
        self,
        params: DeviceParams,
        observer: Observer,
        dt: float = 1e-3,
        velocity: VelocityFilter | None = None,
        controller: Controller | None = None,
        scene: Scene | None = None,
        brake_map: BrakeMap | None = None,
        user_force: str = "observer",
        compiled: bool = True,
    ) -> None:
        if user_force not in USER_FORCE:
            raise ValueError(f"user_force must be one of {USER_FORCE}, got {user_force!r}")
        self.params = params
        self.kin = Kinematics(params)
        self.dyn = Dynamics(params, self.kin)
        # the estimator's optional abilities (estimator.observers), looked up once:
        #: it estimates θ̇ itself from the angles (no velocity filter)
        self.joint_state = isinstance(observer, JointStateEstimator)
        #: it signs the brake torques itself (``jkf_brake``): it is given their magnitudes (and
        #: tells the guard which joints it takes as held)
        self.brakes_in_model = isinstance(observer, BrakeAwareEstimator)
        #: ... and also the signed torques the host expects, for its modes that do not sign them
        #: (``auto``): 6 floats
        self._both = self.brakes_in_model and isinstance(observer, BothBrakeInputs) and (
            observer.brake_input == "both")
        #: force_std(state, J, held, tau_a) -> std of each F̂ component (``auto``)
        self._force_std = observer.force_std if isinstance(observer, ForceConfidence) else None
        if self.joint_state and velocity is not None:
            raise ValueError("a joint-state estimator (with rate()) needs no velocity filter")
        self.estimator = observer
        # with a controller the brakes can hold joints still: guard the unobservable joints
        self.observer = StillJointGuard(observer, STILL_EPS) if controller is not None else observer
        self.dt = float(dt)
        self.velocity = velocity
        self.controller = controller
        #: the controller can hold joints at zero torque itself (ForceApproximation's ``free``)
        self._takes_free = isinstance(controller, ReleasingController) and bool(controller.releases_joints)
        self.scene = scene
        self.brake_map = brake_map
        self.user_force = user_force
        self._doubt = (self.observer.sign_doubt
                       if self.joint_state and isinstance(observer, DirectionDoubt) else None)
        #: the whole cycle in one compiled call, where the assembly has one (estimator.compiled_cycle);
        #: ``compiled=False`` runs the Python stages below, the reference
        self._compiled = CompiledCycle.for_step(self) if compiled else None

    @property
    def compiled(self) -> bool:
        """Whether this step runs the compiled cycle (else the Python stages)."""
        return self._compiled is not None

    def _rates(self, vel, meas: Measurement, obs=None,
               h: float | None = None) -> tuple[tuple | None, mat3.Vec3]:
        if self.joint_state:
            return None, self.observer.rate(obs)
        if self.velocity is None:
            if meas.theta_dot is None:
                raise ValueError("ideal sensing needs θ̇ in the measurement (no velocity filter)")
            return None, meas.theta_dot
        return self.velocity.step(vel, meas.theta, self.dt if h is None else h)

    def initial_state(self, meas: Measurement, x_guess: mat3.Vec3 = HOME) -> StepState:
        if self._compiled is not None:
            return self._compiled.initial_state(meas, x_guess)  # type: ignore[return-value]
        x, J = self.kin.fk_flat(meas.theta, x_guess)
        vel = self.velocity.init(meas.theta) if self.velocity is not None else None
        qd = meas.theta_dot if (self.velocity is None and not self.joint_state) else ZERO3
        terms = self.dyn.terms(meas.theta, qd, x, J)
        xdot = mat3.matvec(terms.Jinv, qd)
        brake = self.brake_map.init() if self.brake_map is not None else None
        return StepState(x, xdot, self.observer.init(terms), ZERO3, vel, meas.t, brake)

    def step(
        self, state: StepState, meas: Measurement, F_d: mat3.Vec3 | None = None
    ) -> tuple[StepState, Command, Telemetry]:
        if type(state) is CompiledState:
            return self._compiled.step(state, meas, F_d)  # type: ignore[union-attr]
        dt = meas.t - state.t
        # the real interval in whole samples (exactly self.dt normally; 2·dt after a lost frame)
        h = self.dt * max(1, round(dt / self.dt))
        vel, qd = self._rates(state.vel, meas, state.obs, h)
        xp, vp = state.x, state.xdot
        try:
            x, J = self.kin.fk_flat(meas.theta, (xp[0] + dt * vp[0], xp[1] + dt * vp[1], xp[2] + dt * vp[2]))
        except WorkspaceError:  # a bad warm start (e.g. after a gap in the data): from home
            x, J = self.kin.fk_flat(meas.theta, HOME)
        terms = self.dyn.terms(meas.theta, qd, x, J)
        obs, tau_hat = self.observer.step(state.obs, terms, state.tau_applied, h)
        if self.joint_state:  # the estimator has just updated θ̇: the rest of the cycle uses it
            qd = self.observer.rate(obs)
            terms = self.dyn.terms(meas.theta, qd, x, J)
        # joints whose direction the estimator is not sure of: the controller releases their
        # brakes (estimator.jump_kf, jkf_brake's SURE_SIGN)
        free = self._sign_doubt(obs) if self.controller is not None else None
        F_hat = mat3.matTvec(J, tau_hat)
        xdot = mat3.matvec(terms.Jinv, qd)
        F_d = ZERO3 if F_d is None else F_d
        tau_cmd, F_disp, F_alt = ZERO3, ZERO3, None
        if self.controller is not None:
            if self.user_force == "sensor":
                if meas.force is None:
                    raise ValueError("user_force='sensor' needs a force reading in the measurement")
                main, alt = (meas.force, None), (F_hat, tau_hat)
            else:
                main, alt = (F_hat, tau_hat), (meas.force, None) if meas.force is not None else None
            tau_cmd, F_d = self._control(terms, x, xdot, meas.t, main[0], main[1], F_d, free)
            F_disp = mat3.matTvec(J, tau_cmd)
            if alt is not None:
                tau_alt, _ = self._control(terms, x, xdot, meas.t, alt[0], alt[1], F_d, free)
                F_alt = mat3.matTvec(J, tau_alt)
        brake, current, tau_applied = state.brake, ZERO3, tau_cmd
        if self.brake_map is not None:
            mag = (abs(tau_cmd[0]), abs(tau_cmd[1]), abs(tau_cmd[2]))
            brake, current = self.brake_map.step(state.brake, mag)
            mag = self.brake_map.torque(brake)
            tau_applied = mag if self.brakes_in_model else self._expected_torque(mag, qd, tau_cmd)
            if self._both:
                tau_applied = (*mag, *self._expected_torque(mag, qd, tau_cmd))
        elif self.brakes_in_model:
            tau_applied = (abs(tau_cmd[0]), abs(tau_cmd[1]), abs(tau_cmd[2]))
            if self._both:
                tau_applied = (*tau_applied, *tau_cmd)
        sing = self.kin.singularity_flat(J, terms.Jinv)
        held = std = None
        guarded = self.observer is not self.estimator
        if guarded:
            sf = obs.still_for
            held = (sf[0] > 0, sf[1] > 0, sf[2] > 0)
        if self._force_std is not None:
            std = self._force_std(obs.inner if guarded else obs, J, held, state.tau_applied)
        tel = Telemetry(meas.t, meas.theta, qd, x, tau_hat, F_hat, F_d, tau_cmd, sing, F_disp, F_alt,
                        std, held)
        new = StepState(x, xdot, obs, tau_applied, vel, meas.t, brake)
        return new, Command(tau_cmd, current), tel

    @staticmethod
    def _expected_torque(mag: mat3.Vec3, qd: mat3.Vec3, tau_cmd: mat3.Vec3) -> mat3.Vec3:
        """Signed brake torque the host expects over the next interval, for the observer.

        The brake model's magnitude (drag included, if the model knows it) opposes a moving
        joint; a still joint gets the command's sign (its real holding torque is unknown, see
        ``StillJointGuard``). (One rule for both paths: ``compiled_cycle._expected``.)"""
        return expected_torque(tuple(mag), tuple(qd), tuple(tau_cmd), STILL_EPS)

    def _control(self, terms, x, xdot, t, F_user, tau_user, F_d, free=None):
        """(τ, F_d) for one user-force input; a scene, if any, sets F_d from that input."""
        S = None
        if self.scene is not None:
            F_d, S = self.scene(t, x, xdot, F_user)
        if tau_user is None:
            tau_user = mat3.matTvec(terms.Jinv, F_user)
        if free is None:
            return self.controller(terms, F_user, F_d, tau_user, S), F_d
        if self._takes_free:
            return self.controller(terms, F_user, F_d, tau_user, S, free=free), F_d
        tau = self.controller(terms, F_user, F_d, tau_user, S)  # a controller of the user's own
        return (0.0 if free[0] else tau[0], 0.0 if free[1] else tau[1], 0.0 if free[2] else tau[2]), F_d

    def _sign_doubt(self, obs) -> tuple[bool, bool, bool] | None:
        """Joints whose motion sign the joint-state estimator doubts (None: none, or no such
        estimator)."""
        if self._doubt is None:
            return None
        d = self._doubt(obs)
        return d if d is not None and (d[0] or d[1] or d[2]) else None
