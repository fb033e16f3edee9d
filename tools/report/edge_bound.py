"""The indistinguishability bound: how well ANY estimator can follow a force edge with these encoders.

After the user's force jumps (a square-wave edge), the encoder counts stay exactly those of the
world where it did not jump for a few samples: the change of acceleration has not yet moved any
joint across a count boundary. An estimator that does not predict the user's future input must
report the same force in both worlds until the counts differ, so in the real world it reports the
old force — at the full angle between old and new force — for at least those samples.

``edge_bound(res)`` replays a run: at each edge it copies the plant, runs the copy on with the
profile frozen at its pre-edge value (the same brake torques, the same hand impedance) and counts
the samples until the host's decoded angles of the two worlds first differ. Every other sample is
taken as estimated perfectly, so the mean direction error it returns is a lower bound for every
causal estimator on that run (the sample at the edge itself always counts: no sensor sees it).
"""

from __future__ import annotations

import copy

import numpy as np

from estimator.metrics import direction_error_deg, valid_mask
from firmware_sim.offline import RunResult, encoder_reading, scenario_params
from firmware_sim.operator import Operator
from firmware_sim.plant import Plant

HORIZON = 100  # samples followed after an edge (far more than any delay seen)


def edge_bound(res: RunResult) -> dict | None:
    """{"edges", "delays" (samples per edge), "mean_direction_error_deg"} for a run with force edges
    (None without any; ideal sensing: every delay is the edge sample itself)."""
    scn = res.scenario
    edges = [e for e in scn.force.edges(scn.duration) if 0.0 < e and e + HORIZON * scn.dt < scn.duration]
    if not edges:
        return None
    params = scenario_params(scn)
    read = (lambda th: tuple(th)) if res.sensing.ideal else encoder_reading(res.sensing)
    dt = scn.dt
    hand = scn.hand
    rest = hand.rest or scn.start
    plant = Plant(params, scn.start, substeps=scn.plant_substeps)
    op = Operator(scn.force, hand.stiffness, hand.damping, rest)
    u = res.u_brake
    controlled = res.controlled
    lost = 0.0
    delays = []
    k = 0
    for e in edges:
        ke = int(round(e / dt))
        while k < ke:  # the real world, replayed (the same torques the run applied)
            _step(plant, op, u[k], controlled, dt)
            k += 1
        frozen = Operator(_frozen(scn.force, (ke - 0.5) * dt), hand.stiffness, hand.damping, rest)
        twin = copy.deepcopy(plant)
        real = copy.deepcopy(plant)
        for i in range(ke, ke + HORIZON):
            if read(real.joint_state()[0]) != read(twin.joint_state()[0]):
                break
            _step(real, op, u[i], controlled, dt)
            _step(twin, frozen, u[i], controlled, dt)
        delays.append(i - ke)
        old = np.asarray(scn.force((ke - 0.5) * dt), float)
        lost += float(direction_error_deg(res.F_true[ke:i], np.tile(old, (i - ke, 1))).sum())
    n = int(valid_mask(res.t, res.F_true).sum())
    return {"edges": len(edges), "delays": delays, "mean_direction_error_deg": lost / n}


def _frozen(profile, t_hold: float):
    return lambda t: profile(min(t, t_hold))


def _step(plant: Plant, op: Operator, u, controlled: bool, dt: float) -> None:
    if controlled:
        plant.step_brakes(dt, op, tuple(u))
    else:
        plant.step(dt, op)
