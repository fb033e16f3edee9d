"""The single-slot mailbox between the app endpoint (its own thread) and the 1 kHz loop.

The endpoint composes the WHOLE control intent (which ControlStep, which desired force, since
when, how long it stays fresh) as one immutable :class:`Intent` and publishes it with one attribute
store; the loop reads the slot once per cycle (one attribute load) and acts on the newest intent.
Both are atomic under the GIL, so there is no lock for either side to wait on, and a newer intent
simply replaces one the loop has not seen yet: an intent is a state, not an event, so losing an
older one loses nothing (the last command wins, as it would one cycle later anyway).

Everything expensive (validating a message, building a scene's ControlStep) happens in the
endpoint's thread before the store; the loop only compares, copies a tuple and checks an age.
"""

from __future__ import annotations

import itertools
import time
from typing import NamedTuple

from estimator.mat3 import ZERO3, Vec3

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


class Mailbox:
    """One slot: ``post`` from the endpoint's thread, ``slot`` read by the loop once per cycle."""

    def __init__(self) -> None:
        self.slot: Intent | None = None  # None: no app has commanded; the daemon's own scene runs
        self._seq = itertools.count(1)

    def post(self, kind: str, step: object, *, force: Vec3 = ZERO3, stale_limit: float = DEFAULT_STALE_LIMIT,
             scene: dict | None = None) -> Intent:
        """Publish a new intent (replacing any the loop has not read yet); returns it."""
        if kind not in KINDS:
            raise ValueError(f"intent kind must be one of {', '.join(KINDS)}, got {kind!r}")
        intent = Intent(next(self._seq), kind, step, force, time.perf_counter_ns(),
                        int(round(stale_limit * 1e9)), scene if scene is not None else {"type": "none"})
        self.slot = intent  # one store: the loop sees the old intent or this one, never a mix
        return intent


__all__ = ["DEFAULT_STALE_LIMIT", "FORCE", "Intent", "KINDS", "Mailbox", "RELEASE", "SCENE"]
