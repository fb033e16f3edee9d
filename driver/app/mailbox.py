"""What an app asks of the 1 kHz loop: an :class:`Intent`, the whole of it at once.

The endpoint composes the WHOLE control intent (which ControlStep, which desired force, since
when, how long it stays fresh) and publishes it into the single-slot mailbox in shared memory
(driver/app/shared.py); the loop reads the slot once per cycle and acts on the newest intent. An
intent is a state, not an event, so a newer one replacing one the loop has not seen yet loses
nothing (the last command wins, as it would one cycle later anyway).
"""

from __future__ import annotations

from typing import NamedTuple

from estimator.mat3 import Vec3

#: what an intent asks the loop to do
FORCE = "force"  # render the app's desired force (stale → zero)
SCENE = "scene"  # run the app's scene in the loop
RELEASE = "release"  # no scene, zero desired force: brakes released
KINDS = (FORCE, SCENE, RELEASE)

DEFAULT_STALE_LIMIT = 0.100  # [s] a set_force older than this falls back to zero desired force


class Intent(NamedTuple):
    seq: int  # increasing; the loop acts when the slot holds a new intent
    kind: str  # FORCE, SCENE or RELEASE
    step: object  # the ControlStep to run (a controlled step: the app's force step or a scene's)
    force: Vec3  # desired force [N] (FORCE; ZERO3 otherwise)
    stamp_ns: int  # time.perf_counter_ns() when the endpoint received the command
    stale_ns: int  # FORCE: age [ns] beyond which the loop renders zero desired force instead
    scene: dict  # the scene as the daemon's vocabulary describes it ({"type": "none"} for FORCE)


__all__ = ["DEFAULT_STALE_LIMIT", "FORCE", "Intent", "KINDS", "RELEASE", "SCENE"]
