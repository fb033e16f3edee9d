"""The app endpoint's message contract: parsing and checking what clients send.

Every message is a JSON object with a ``"type"``. Client → server (units SI)::

    {"type": "subscribe", "rate": R}              state messages at R Hz (1 ≤ R ≤ 1000; device time)
    {"type": "unsubscribe"}
    {"type": "set_force", "force": [fx, fy, fz]}  desired force [N]; the controller renders its
                                                  passive approximation; stale after the limit
    {"type": "set_scene", "scene": {...}}         the daemon's [scene] vocabulary: wall, sphere,
                                                  viscous, profile, none
    {"type": "release"}                           no scene, brakes at zero; gives up control
    {"type": "set_stale_limit", "stale_limit": S} S [s], 0.002 ≤ S ≤ 10 (default 0.1)
    {"type": "ping"}                              answered by {"type": "pong", "t": ...}

Any of them may carry an ``"id"`` (a string of ≤ 64 characters or a finite number): the server then
answers it, ``{"type": "ack", "id": ..., "of": TYPE}`` or ``{"type": "error", "id": ..., ...}``.
A message that cannot be acted on is always answered with ``{"type": "error", "message": ...}``;
no input is fatal. :func:`parse` never raises for any input: it returns a :class:`Command` or a
:class:`Rejected`.
"""

from __future__ import annotations

import json
import math
from typing import Any, NamedTuple

VERSION = 1
RATE_MIN, RATE_MAX = 1.0, 1000.0  # [Hz]
STALE_MIN, STALE_MAX = 0.002, 10.0  # [s]
MAX_ID_CHARS = 64

#: message type -> (required keys, optional keys), besides "type" and "id"
SCHEMA: dict[str, tuple[frozenset[str], frozenset[str]]] = {
    "subscribe": (frozenset({"rate"}), frozenset()),
    "unsubscribe": (frozenset(), frozenset()),
    "set_force": (frozenset({"force"}), frozenset()),
    "set_scene": (frozenset({"scene"}), frozenset()),
    "release": (frozenset(), frozenset()),
    "set_stale_limit": (frozenset({"stale_limit"}), frozenset()),
    "ping": (frozenset(), frozenset()),
}
COMMANDS = ("set_force", "set_scene", "release")  # the messages that need control of the device


class Command(NamedTuple):
    type: str
    value: Any  # rate [Hz], force (3 floats) [N], scene dict (unchecked here), stale limit [s], None
    id: str | float | None


class Rejected(NamedTuple):
    message: str  # why, for the error reply
    id: str | float | None  # the message's id when it had a usable one


def _no_constants(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


def _number(v: Any) -> float | None:
    """A finite float, or None (bools, strings, NaN/inf, ints too large for a float)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def vector3(v: Any, what: str) -> tuple[float, float, float] | str:
    """Three finite numbers, or the reason they are not."""
    if not isinstance(v, list):
        return f"{what} must be a list of 3 numbers, got {type(v).__name__}"
    if len(v) != 3:
        return f"{what} must be a list of 3 numbers, got {len(v)}"
    out = [_number(c) for c in v]
    if any(c is None for c in out):
        return f"{what} must be 3 finite numbers, got {json.dumps(v)[:80]}"
    return (out[0], out[1], out[2])  # type: ignore[return-value]


def _id(doc: dict) -> tuple[str | float | None, str | None]:
    if "id" not in doc:
        return None, None
    v = doc["id"]
    if isinstance(v, str) and len(v) <= MAX_ID_CHARS:
        return v, None
    n = _number(v)
    if n is not None:
        return (int(n) if isinstance(v, int) else n), None
    return None, f"id must be a string of at most {MAX_ID_CHARS} characters or a finite number"


def parse(raw: str | bytes) -> Command | Rejected:
    """One client message → a checked Command, or the reason it was rejected (never raises)."""
    if not isinstance(raw, str):
        return Rejected("expected a text frame holding a JSON object, got a binary frame", None)
    try:
        doc = json.loads(raw, parse_constant=_no_constants)
    except (ValueError, RecursionError) as err:
        return Rejected(f"not valid JSON: {str(err)[:120]}", None)
    if not isinstance(doc, dict):
        return Rejected(f"expected a JSON object with a \"type\", got {type(doc).__name__}", None)
    mid, bad_id = _id(doc)
    if bad_id:
        return Rejected(bad_id, None)
    kind = doc.get("type")
    if not isinstance(kind, str) or kind not in SCHEMA:
        return Rejected(f"unknown message type {json.dumps(kind)[:40]}: expected one of "
                        + ", ".join(SCHEMA), mid)
    need, may = SCHEMA[kind]
    keys = set(doc) - {"type", "id"}
    if need - keys:
        return Rejected(f"{kind}: missing key {sorted(need - keys)[0]!r}", mid)
    if keys - need - may:
        return Rejected(f"{kind}: unknown key {sorted(keys - need - may)[0]!r}: expected "
                        + (", ".join(sorted(need | may)) or "no other keys"), mid)
    value: Any = None
    if kind == "subscribe":
        r = _number(doc["rate"])
        if r is None or not RATE_MIN <= r <= RATE_MAX:
            return Rejected(f"subscribe: rate must be a number {RATE_MIN:g}..{RATE_MAX:g} Hz, "
                            f"got {json.dumps(doc['rate'])[:40]}", mid)
        value = r
    elif kind == "set_force":
        f = vector3(doc["force"], "set_force: force")
        if isinstance(f, str):
            return Rejected(f, mid)
        value = f
    elif kind == "set_scene":
        if not isinstance(doc["scene"], dict):
            return Rejected("set_scene: scene must be an object with a \"type\" (wall, sphere, viscous, "
                            "profile, none)", mid)
        value = doc["scene"]
    elif kind == "set_stale_limit":
        s = _number(doc["stale_limit"])
        if s is None or not STALE_MIN <= s <= STALE_MAX:
            return Rejected(f"set_stale_limit: stale_limit must be a number {STALE_MIN:g}..{STALE_MAX:g} s, "
                            f"got {json.dumps(doc['stale_limit'])[:40]}", mid)
        value = s
    return Command(kind, value, mid)


def clamp_force(f: tuple[float, float, float], limit: float) -> tuple[tuple[float, float, float], bool]:
    """``f`` scaled down to norm ``limit`` [N] if longer (direction kept); (force, clamped?)."""
    n = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    if n <= limit:
        return f, False
    s = limit / n
    return (f[0] * s, f[1] * s, f[2] * s), True


def numbers_json(values: dict[str, float | list[float]]) -> str:
    """A JSON object of numbers (keys: identifiers), NaN and ±inf as null (no value, e.g. no TRUTH
    frame yet): JSON has no NaN, and a browser's JSON.parse refuses the bare token. Only for
    numbers and identifier keys: the replacement would also hit the text of a string."""
    text = json.dumps(values, separators=(",", ":"))
    return text.replace("-Infinity", "null").replace("Infinity", "null").replace("NaN", "null")


__all__ = ["COMMANDS", "Command", "RATE_MAX", "RATE_MIN", "Rejected", "SCHEMA", "STALE_MAX", "STALE_MIN",
           "VERSION", "clamp_force", "numbers_json", "parse", "vector3"]
