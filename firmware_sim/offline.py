"""Offline runner: the plant (truth) and the host's ControlStep, sample by sample, no bus.

The same ControlStep the daemon runs; only the shell differs. Each sample k:
measure θ, θ̇ (and the true hand force, the "force sensor") → ControlStep → the brake node's
model turns the current command into torque magnitudes → integrate the plant over one period.
Scenarios with no desired force (S1, S2) run in free motion: no controller, brakes released.

Sensing (``estimator.sensing.Sensing``): ideal by default (true θ, θ̇, as the paper). With
``encoder_kalman`` the host sees what the bus delivers — the plant's θ quantised by the encoder
node's own function (floor, staggered mounting offsets), put in the wire unit, decoded by the
host's decode — and no θ̇: ControlStep estimates it with the Kalman velocity filter.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from driver.protocol import WIRE_BITS, decode_angles
from estimator import mat3
from estimator.assembly import build_step
from estimator.control_step import Measurement
from estimator.device_file import plant_params as apply_plant
from estimator.hysteresis import LinearBrakeMap, calibrate
from estimator.params import PAPER, DeviceParams
from estimator.registry import NAMES, PAPER_OBSERVERS, make_estimator
from estimator.scenario import Scenario
from estimator.sensing import Sensing, decode_register
from firmware_sim.brake import ParticleBrake, brake_for_scenario
from firmware_sim.brake_node import CommandedBrake
from firmware_sim.encoder_node import quantise, to_wire
from firmware_sim.operator import Operator
from firmware_sim.plant import Plant

#: the paper's observers (fed θ̇: true, or from the Kalman velocity filter) and the model-based
#: joint-state estimators for encoder sensing (estimator.jump_kf: they estimate θ̇ themselves);
#: the names of estimator.registry
OBSERVERS = PAPER_OBSERVERS
ESTIMATORS = NAMES
ZERO3 = mat3.ZERO3
KEYS = ("x", "theta", "theta_dot", "F_true", "F_hat", "tau_true", "tau_hat", "F_d", "tau_cmd",
        "tau_expected", "tau_brake", "F_disp", "F_disp_true", "theta_dot_hat", "u_brake")


@dataclass
class RunResult:
    scenario: Scenario
    estimator: str
    gain: float
    t: np.ndarray
    x: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    F_true: np.ndarray  # hand force on the handle [N]
    F_hat: np.ndarray  # its estimate [N]
    tau_true: np.ndarray  # J⁻ᵀ F_true [N·m]
    tau_hat: np.ndarray
    F_d: np.ndarray  # desired device force [N]
    tau_cmd: np.ndarray  # brake torque the host asked for (signed) [N·m]
    tau_expected: np.ndarray  # brake torque the host's brake model expects (signed) [N·m]
    tau_brake: np.ndarray  # brake torque the plant applied [N·m]
    F_disp: np.ndarray  # controller output Jᵀτ with the input it used [N]
    F_disp_true: np.ndarray  # controller output on the same state with the true force [N]
    wall_s: float
    controlled: bool = False
    user_force: str = "observer"
    compensated: bool = False
    sensing: Sensing = Sensing()
    theta_dot_hat: np.ndarray | None = None  # the rate the host used (= theta_dot when ideal)
    u_brake: np.ndarray | None = None  # brake torque magnitudes the plant received [N·m] (0: free)
    params: DeviceParams | None = None  # the host's model
    plant: DeviceParams | None = None  # the truth's (≠ params with a scenario's ``plant``)
    F_hat_std: np.ndarray | None = None  # std of each F̂ component [N], from an estimator that says
    held: np.ndarray | None = None  # joints the still-joint guard took as held (bool), if guarded

    @property
    def realtime_factor(self) -> float:
        return float(self.scenario.duration / self.wall_s)


def observer_for(scn: Scenario, estimator: str, params: DeviceParams, bits: int = 24):
    """The estimator's observer (estimator.registry) with the scenario's gains; ``bits``: the encoder
    resolution a joint-state estimator is built for (24: ideal angles)."""
    return make_estimator(estimator, params, bits=bits, dt=scn.dt, gains=scn.observer)


def scenario_params(scn: Scenario, base: DeviceParams = PAPER) -> DeviceParams:
    return base if scn.gravity else base.without_gravity()


def plant_for(scn: Scenario, host: DeviceParams) -> DeviceParams:
    """The truth's parameters for ``scn`` run against the host model ``host``: its ``plant``
    overrides applied (estimator/device_file.py), else the host's own."""
    return apply_plant(host, scn.plant, f"scenario {scn.id!r}")


@functools.lru_cache(maxsize=4)
def identified_host_model(params: DeviceParams, n: int = 24, plant: DeviceParams | None = None):
    """(model, report): the host's own Preisach model and coil lag, identified (NNLS) from
    current sweeps run on the emulated brake (the ``plant``'s, default the host's own) — never read
    from the simulator's parameters."""
    return calibrate(ParticleBrake(plant or params, hysteresis=True), params, n=n)


def host_brake_map(scn: Scenario, params: DeviceParams, compensated: bool, dt: float,
                   plant: DeviceParams | None = None):
    if compensated:
        return identified_host_model(params, plant=None if plant == params else plant)[0].compensator(dt)
    return LinearBrakeMap(params)


def encoder_reading(sensing: Sensing, plant_offsets: tuple = ZERO3,
                    host_offsets: tuple = ZERO3) -> Callable[[tuple], tuple]:
    """True θ → the angles the host decodes, exactly as on the bus: the encoder node's quantiser
    (floor, mounting offsets: the plant's device-file offsets plus the sensing's sub-count ones),
    its wire conversion, then the host decode (half-count corrected) less the host's device-file
    offsets. Above 16 bits (offline-only "noise-free" checks) the register value is decoded directly."""
    b, sub = sensing.encoder_bits, sensing.offsets_rad
    o0, o1, o2 = (sub[0] + plant_offsets[0], sub[1] + plant_offsets[1], sub[2] + plant_offsets[2])
    h0, h1, h2 = host_offsets
    if b <= WIRE_BITS:
        def read(th):
            a = decode_angles((to_wire(quantise(th[0], b, o0), b), to_wire(quantise(th[1], b, o1), b),
                               to_wire(quantise(th[2], b, o2), b)), b)
            return a if not (h0 or h1 or h2) else (a[0] - h0, a[1] - h1, a[2] - h2)
        return read
    return lambda th: (decode_register(quantise(th[0], b, o0), b) - h0,
                       decode_register(quantise(th[1], b, o1), b) - h1,
                       decode_register(quantise(th[2], b, o2), b) - h2)


def run_scenario(
    scn: Scenario,
    estimator: str = "momentum",
    params: DeviceParams | None = None,
    progress: Callable[[int, int], None] | None = None,
    observer=None,
    user_force: str = "observer",
    compensated: bool = False,
    sensing: Sensing | None = None,
    plant_params: DeviceParams | None = None,
    record: Callable[[object, object], None] | None = None,
) -> RunResult:
    """One scenario, sample by sample (module docstring). ``params`` is the host's model (default:
    the paper's, gravity as the scenario says); ``plant_params`` the truth's (default: the
    scenario's ``plant`` applied to it). ``record(state, telemetry)``, if given, is called after
    every ControlStep (e.g. to log an estimator's internals)."""
    params = params or scenario_params(scn)
    plant_p = plant_params or plant_for(scn, params)
    sensing = sensing or Sensing()
    obs = observer or observer_for(scn, estimator, params, 24 if sensing.ideal else sensing.encoder_bits)
    dt = scn.dt
    n = int(round(scn.duration / dt))  # samples at t = 0, dt, …, duration − dt
    plant = Plant(plant_p, scn.start, substeps=scn.plant_substeps)
    hand = scn.hand
    op = Operator(scn.force, hand.stiffness, hand.damping, hand.rest or scn.start)
    controlled = scn.controlled
    read = (None if sensing.ideal
            else encoder_reading(sensing, plant_p.encoder_offsets, params.encoder_offsets))
    # a joint-state estimator (e.g. the augmented Kalman filter) estimates θ̇ itself: build_step drops
    # the velocity filter then
    step = build_step(params, obs, dt=dt, velocity=sensing.velocity_filter(dt), controlled=controlled,
                      scene=scn.make_scene(),
                      brake_map=host_brake_map(scn, params, compensated, dt, plant_p) if controlled else None,
                      user_force=user_force)
    # the brake as the commands reach it through the brake node (boot, wire resolution)
    brake = CommandedBrake(brake_for_scenario(scn.hysteresis, plant_p)) if controlled else None

    rows: list[tuple] = []
    append = rows.append
    stds: list = []
    helds: list = []
    theta, qd = plant.joint_state()
    meas0 = Measurement(0.0, theta, qd) if read is None else Measurement(0.0, read(theta))
    state = step.initial_state(meas0, scn.start)
    desired = scn.desired
    every = max(1, n // 100)
    wall0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        ps = plant.state
        theta, qd = plant.joint_state()
        F_true = op.force(t, ps.x, ps.xdot)
        if read is None:
            meas = Measurement(t, theta, qd, F_true)
        else:  # encoder counts only: no true θ̇ on the host side
            meas = Measurement(t, read(theta), None, F_true)
        state, cmd, tel = step.step(state, meas, desired(t))
        if tel.F_hat_std is not None:
            stds.append(tel.F_hat_std)
        if tel.held is not None:
            helds.append(tel.held)
        if record is not None:
            record(state, tel)
        tau_true = mat3.solve(mat3.transpose(plant.jacobian), F_true)
        if brake is not None:
            u = brake.step(cmd.current, dt)
            plant.step_brakes(dt, op, u)
        else:
            u = ZERO3
            plant.step(dt, op)
        F_disp_true = tel.F_disp if tel.F_disp_alt is None or user_force == "sensor" else tel.F_disp_alt
        append((ps.x, theta, qd, F_true, tel.F_hat, tau_true, tel.tau_hat, tel.F_d, cmd.tau,
                state.tau_applied[:3], plant.brake_torque, tel.F_disp, F_disp_true, tel.theta_dot, u))
        if progress is not None and k % every == 0:
            progress(k, n)
    wall = time.perf_counter() - wall0
    if progress is not None:
        progress(n, n)
    arr = np.array(rows, dtype=float)  # (n, len(KEYS), 3)
    out = {key: arr[:, i, :] for i, key in enumerate(KEYS)}
    return RunResult(scn, estimator, obs.gain, np.arange(n) * dt, wall_s=wall, controlled=controlled,
                     user_force=user_force, compensated=compensated, sensing=sensing, params=params,
                     plant=plant_p, F_hat_std=np.array(stds, dtype=float) if len(stds) == n else None,
                     held=np.array(helds, dtype=bool) if len(helds) == n else None, **out)
