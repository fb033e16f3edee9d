"""The one way to assemble a :class:`~estimator.control_step.ControlStep`: estimator, velocity filter,
controller and brake map, from what a shell knows (the daemon's config, a scenario offline, a HIL
run). The offline runner, the daemon, the demo and the HIL plugin all call :func:`build_step`, so a
scenario run offline and through the bus computes the same cycle.
"""

from __future__ import annotations

from .control_step import USER_FORCE, BrakeMap, Controller, ControlStep, Scene, VelocityFilter
from .force_approx import ForceApproximation
from .hysteresis import LinearBrakeMap
from .observers import JointStateEstimator, Observer
from .params import DeviceParams
from .registry import make_estimator
from .scenario import ObserverGains


def build_step(params: DeviceParams, estimator: str | Observer, *, dt: float = 1e-3, bits: int = 24,
               velocity: VelocityFilter | None = None, gains: ObserverGains | None = None,
               gain: float | None = None, controlled: bool = False, scene: Scene | None = None,
               brake_map: BrakeMap | None = None, user_force: str = "observer",
               controller: Controller | None = None) -> ControlStep:
    """The ControlStep of one host.

    ``estimator`` is a registry name (``estimator.registry``; ``bits``, ``gains`` and ``gain`` build
    it) or an observer object. ``velocity`` is the host's velocity filter (None: ideal sensing);
    a joint-state estimator gets none, it estimates θ̇ itself. ``controlled``: run the
    force-approximation controller (desired force from ``scene``, or the ``F_d`` passed to each
    step) and map torques to currents with ``brake_map`` (default: the linear map, the paper's);
    otherwise free motion, brakes released. ``controller`` replaces the force-approximation
    controller (e.g. a log replay's: the torque the logged command applied)."""
    if user_force not in USER_FORCE:
        raise ValueError(f"user_force must be one of {USER_FORCE}, got {user_force!r}")
    obs = (make_estimator(estimator, params, bits=bits, dt=dt, gains=gains, gain=gain)
           if isinstance(estimator, str) else estimator)
    if isinstance(obs, JointStateEstimator):
        velocity = None
    if not controlled:
        return ControlStep(params, obs, dt=dt, velocity=velocity)
    ctrl = controller if controller is not None else ForceApproximation(params, dt=dt)
    return ControlStep(params, obs, dt=dt, velocity=velocity, controller=ctrl,
                       scene=scene, brake_map=brake_map if brake_map is not None else LinearBrakeMap(params),
                       user_force=user_force)
