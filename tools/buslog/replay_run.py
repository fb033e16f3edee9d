"""Estimators over a recorded log: the daemon's ControlStep, without a simulator or a bus.

:func:`replay` runs one estimator over a :class:`~tools.buslog.logread.HostView` exactly as the
daemon's ``_update`` runs it live: Measurement(k·dt, θ) per fresh sample, the state (re)initialised
at the first sample, at every resynchronisation (``delta == 0``) and after a step that raised.

Two ways to know what the brakes did, per estimator:

* **closed** — the estimator the daemon ran (the config's ``observer.kind``): the daemon's own
  ControlStep (``driver.daemon.build_step``: the config's scene and controller too), which
  recomputes the commands; they are compared with the logged BRAKE_CMD frames
  (``commands_reproduced``) and the estimate equals the daemon's telemetry sample for sample;
* **logged** — any other estimator: its own controller would have sent other commands and moved
  the device elsewhere, so it is told the commands that were sent. :class:`LoggedCommand`
  stands in for the controller and returns the torque each logged current gives through the host's
  brake model (k_t·I), opposing the joint's motion, or, for a joint at rest, the hand's push; the
  ControlStep then treats it as it treats its own command (brake map, still-joint guard).
  A free-motion log with no current in it replays in free motion (no controller, like the daemon's).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from driver.config import DaemonConfig, make_observer, make_velocity
from driver.daemon import build_step as daemon_step
from estimator.assembly import build_step
from estimator.control_step import ControlStep, Measurement
from estimator.force_approx import STILL_EPS
from estimator.mat3 import ZERO3, Vec3
from estimator.metrics import table3
from estimator.params import HOME, DeviceParams
from estimator.registry import spec
from tools.buslog.logread import HostView

METRICS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")
#: half the wire's current step [A]: a recomputed command equal to the logged one within it is the same
_HALF_LSB = 0.5e-4 + 1e-9


class LoggedCommand:
    """A controller that returns the torque of the logged command of the current sample (``current``,
    set by the replay before each step); joints the estimator releases are not released: the logged
    command was applied to them."""

    releases_joints = True  # ControlStep passes ``free``, which a logged command ignores

    def __init__(self, params: DeviceParams) -> None:
        self.k = params.brake_max_torque / params.brake_max_current  # [N·m/A]
        self.max = params.brake_max_torque
        self.current: Vec3 = ZERO3

    def __call__(self, terms, F_user, F_d, tau_user, S=None, *, free=None) -> Vec3:
        qd, out = terms.theta_dot, [0.0, 0.0, 0.0]
        for i in range(3):
            mag = min(self.k * self.current[i], self.max)
            if mag <= 0.0:
                continue
            push = qd[i] if abs(qd[i]) > STILL_EPS else tau_user[i]  # a held joint: against the hand
            out[i] = -mag if push > 0.0 else mag
        return (out[0], out[1], out[2])


@dataclass
class Replay:
    """One estimator over a log: per sample F̂, θ̇, x and the command; its metrics."""

    estimator: str
    mode: str  # "closed" or "logged"
    gain: float | None
    F_hat: np.ndarray
    theta_dot: np.ndarray
    x: np.ndarray
    current: np.ndarray  # closed: the recomputed command; logged: the logged one [A]
    step_errors: int
    metrics: dict | None  # Table 3 against the TRUTH frames (None without them)
    commands_reproduced: tuple[int, int] | None  # closed: (equal to the logged, samples answered)

    def row(self) -> dict:
        out = {"estimator": self.estimator, "mode": self.mode, "gain": self.gain,
               "step_errors": self.step_errors}
        if self.metrics is not None:
            out.update(self.metrics)
        if self.commands_reproduced is not None:
            out["commands_reproduced"] = list(self.commands_reproduced)
        return out


def _logged_controlled(view: HostView, cfg: DaemonConfig) -> bool:
    return cfg.controlled or bool(np.any(view.command > 0.0))


def make_step(view: HostView, cfg: DaemonConfig, name: str) -> tuple[ControlStep, LoggedCommand | None, str]:
    """(ControlStep, LoggedCommand or None, mode) for estimator ``name`` on this log."""
    if name == cfg.observer:
        return daemon_step(cfg), None, "closed"
    c = replace(cfg, observer=name, observer_gain=None)
    params = c.params()
    ctrl = LoggedCommand(params) if _logged_controlled(view, cfg) else None
    step = build_step(params, make_observer(c, params), dt=c.dt, velocity=make_velocity(c),
                      controlled=ctrl is not None, controller=ctrl)
    return step, ctrl, "logged"


def replay(view: HostView, cfg: DaemonConfig, name: str) -> Replay:
    """Run estimator ``name`` over the log (module docstring)."""
    spec(name)  # a ValueError naming the known ones
    step, ctrl, mode = make_step(view, cfg, name)
    n, dt = view.n, cfg.dt
    scn = cfg.scenario
    x_guess = scn.start if scn is not None else HOME
    F_hat, qd, x, cur = (np.full((n, 3), np.nan) for _ in range(4))
    state, errors = None, 0
    for i in range(n):
        th = view.theta[i]
        meas = Measurement(int(view.k[i]) * dt, (float(th[0]), float(th[1]), float(th[2])))
        try:
            if state is None or view.delta[i] == 0:
                state = step.initial_state(meas, x_guess)
            if ctrl is not None:
                c = view.command[i]
                ctrl.current = (float(c[0]), float(c[1]), float(c[2]))
            state, command, tel = step.step(state, meas)
        except Exception:  # the daemon sends zero current and re-initialises at the next sample
            state, errors = None, errors + 1
            cur[i] = 0.0
            continue
        F_hat[i], qd[i], x[i], cur[i] = tel.F_hat, tel.theta_dot, tel.x, command.current
    gain = cfg.gain() if mode == "closed" else replace(cfg, observer=name, observer_gain=None).gain()
    reproduced = None
    if mode == "closed":
        cur = np.where(np.isnan(cur), 0.0, cur)
        same = np.all(np.abs(cur - view.answer) <= _HALF_LSB, axis=1) & view.answered
        reproduced = (int(same.sum()), int(view.answered.sum()))
    else:
        cur = view.command.copy()
    return Replay(name, mode, gain, F_hat, qd, x, cur, errors, metrics(view, F_hat, cfg), reproduced)


def metrics(view: HostView, F_hat: np.ndarray, cfg: DaemonConfig) -> dict | None:
    """Table 3 over the samples with a TRUTH frame (and, with a profile scene, edges excluded)."""
    ok = np.isfinite(view.F_true).all(axis=1) & np.isfinite(F_hat).all(axis=1)
    if not ok.any():
        return None
    t = view.t[ok]
    out = table3(t, view.F_true[ok], F_hat[ok])
    row = {k: out[k] for k in METRICS}
    row["samples"] = out["samples"]
    scn = cfg.scenario
    if scn is not None:
        edges = scn.force.edges(float(view.t[-1]) + cfg.dt)
        ex = table3(t, view.F_true[ok], F_hat[ok], edges, scn.edge_window)
        row["edges_excluded"] = {k: ex[k] for k in METRICS} | {"samples": ex["samples"]}
    return row
