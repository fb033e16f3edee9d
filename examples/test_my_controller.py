"""Testing YOUR controller on the emulated device, with the `haptics` pytest plugin.

    pytest examples/test_my_controller.py                       # in-process virtual bus
    pytest examples/test_my_controller.py --hil-interface hub   # emulator in another process

The controller below is yours: it sees only what a real host sees — the encoder angles θ [rad]
at each sample — and returns three brake coil currents [A]. ``hil_device(...)`` gives a started
device in lockstep (it advances one sample per command you send, so the result does not depend
on the machine's speed); ``dev.run(controller, duration=...)`` is the host loop. At teardown the
brakes always go back to zero current.

The physics checked: a hand pushes the handle for 60 ms and lets go. Released brakes leave only
their own viscous drag to slow it; with the viscous brake field the handle must lose its kinetic
energy much faster after the hand lets go, and stop sooner.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from estimator.kinematics import Kinematics
from estimator.params import PAPER

PUSH = """
[[scenario]]
id = "push"
name = "a 60 ms push along x, then the hand lets go"
duration = 0.5
start = [0.0, 0.0, 0.110]
force.x = [{ type = "step", amplitude = 1.0, time = 0.0 }, { type = "step", amplitude = -1.0, time = 0.06 }]
"""
RELEASE = 0.06  # [s] the hand lets go


class ViscousBrakes:
    """Brake current ∝ joint speed, the speed from the encoder angles over a short window."""

    def __init__(self, gain: float, window: int = 5, dt: float = 1e-3, max_current: float = 0.5) -> None:
        self.gain, self.window, self.dt, self.max = gain, window, dt, max_current  # gain [A/(rad/s)]
        self.past: deque = deque(maxlen=window + 1)

    def __call__(self, t: float, theta: tuple[float, float, float]) -> tuple[float, float, float]:
        self.past.append(theta)
        if len(self.past) <= self.window:
            return (0.0, 0.0, 0.0)
        old = self.past[0]
        span = self.window * self.dt
        return tuple(min(self.gain * abs(th - o) / span, self.max) for th, o in zip(theta, old, strict=True))


def released(t: float, theta) -> tuple[float, float, float]:
    return (0.0, 0.0, 0.0)


def kinetic_energy(run, mass: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(t, ½ m |ẋ|²) from the host's own data: FK of the decoded angles, speed over 10 ms."""
    kin = Kinematics(PAPER.without_gravity())
    x = np.array([kin.fk(th) for th in run.theta])
    lag = 10
    v = (x[lag:] - x[:-lag]) / (run.t[lag:] - run.t[:-lag])[:, None]
    return run.t[lag:], 0.5 * mass * np.sum(v * v, axis=1)


def test_a_viscous_brake_field_takes_the_energy_out_faster_than_free_motion(hil_device, tmp_path) -> None:
    path = tmp_path / "push.toml"
    path.write_text(PUSH)
    free = hil_device("push", scenario_file=path).run(released, duration=0.3)
    braked = hil_device("push", scenario_file=path).run(ViscousBrakes(gain=0.05), duration=0.3)

    kept = {}
    for name, run in (("free", free), ("braked", braked)):
        t, e = kinetic_energy(run)
        e1, e2 = np.interp([RELEASE + 0.01, RELEASE + 0.04], t, e)  # 10 ms and 40 ms after the release
        assert e1 > 0.0, f"{name}: the push did not move the handle"
        kept[name] = e2 / e1
    # the fraction of its energy the handle keeps over those 30 ms: far smaller with the brake field
    assert kept["braked"] < 0.1 * kept["free"], kept
    travel = {name: np.linalg.norm(run.theta[-1] - run.theta[0]) for name, run in (("free", free),
                                                                                   ("braked", braked))}
    assert travel["braked"] < 0.5 * travel["free"], travel  # and it stops sooner (joint-space travel)
    assert braked.currents.max() > 0.0 and free.currents.max() == 0.0
