"""The scene vocabulary as data: one schema for the daemon's ``[scene]``, a scenario file's
``scene = {...}`` and an app's ``set_scene``, parsed into a checked dict and built into the
scene callables of ``estimator.scenes``.

Types: ``wall`` (``point``, ``normal``), ``sphere`` (``center``, ``radius``, ``inside``), both with
optional ``normal_weight``, ``margin`` [m] and ``damping`` [N·s/m]; ``viscous`` (``b`` [N·s/m]);
``none`` (free motion). The daemon adds ``profile`` (a scenario's desired force of time), which it
resolves itself. Errors are :class:`SceneError`, carrying the key and the rest of the sentence,
so each caller names the key in its own words (``config key 'scene.radius': expected …``).
"""

from __future__ import annotations

import math
from typing import Any

from .force_approx import NORMAL_WEIGHT
from .scenes import Sphere, Viscous, Wall

#: the keys each surface/field type takes (besides ``type``)
SURFACE_KEYS: dict[str, set[str]] = {
    "none": set(),
    "wall": {"point", "normal", "normal_weight", "margin", "damping"},
    "sphere": {"center", "radius", "inside", "normal_weight", "margin", "damping"},
    "viscous": {"b"},
}
_NEEDS = {"wall": ("point", "normal"), "sphere": ("center", "radius"), "viscous": ("b",)}


class SceneError(ValueError):
    """A scene key or value is wrong: ``key`` and ``text`` (the sentence after the key)."""

    def __init__(self, key: str, text: str) -> None:
        super().__init__(f"scene.{key}{text}")
        self.key, self.text = key, text


def _expected(key: str, expected: str, got: Any) -> SceneError:
    return SceneError(key, f": expected {expected}, got {got!r}")


def _number(v: Any, key: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _expected(key, "a finite number", v)
    if positive and not v > 0:
        raise _expected(key, "a number > 0", v)
    if nonneg and v < 0:
        raise _expected(key, "a number ≥ 0", v)
    return float(v)


def _vec3(v: Any, key: str) -> tuple[float, float, float]:
    if not isinstance(v, list | tuple) or len(v) != 3:
        raise _expected(key, "a list of 3 numbers [m]", v)
    return tuple(_number(e, f"{key}[{i}]") for i, e in enumerate(v))  # type: ignore[return-value]


def parse_surface(sec: dict, kind: str, extra: set[str] = frozenset()) -> dict:
    """Check the keys of a ``kind`` scene (one of :data:`SURFACE_KEYS`); the normalised dict.

    ``extra``: keys the caller handles itself and that are allowed in ``sec`` (none here)."""
    bad = sorted(set(sec) - {"type"} - SURFACE_KEYS[kind] - set(extra))
    if bad:
        raise SceneError(bad[0], f" does not apply to scene type {kind!r}: expected "
                         + (", ".join(sorted(SURFACE_KEYS[kind])) or "no other keys"))
    out: dict[str, Any] = {"type": kind}
    for k in _NEEDS.get(kind, ()):
        if k not in sec:
            what = " and ".join(_NEEDS[kind]) if kind != "viscous" else "b [N·s/m]"
            raise SceneError(k, f" is missing: a {kind} scene needs {what}")
    if kind in ("wall", "sphere"):
        for k in ("point", "normal", "center"):
            if k in sec:
                out[k] = _vec3(sec[k], k)
        if "radius" in sec:
            out["radius"] = _number(sec["radius"], "radius", positive=True)
        if "inside" in sec:
            if not isinstance(sec["inside"], bool):
                raise _expected("inside", "true or false", sec["inside"])
            out["inside"] = sec["inside"]
        out["normal_weight"] = _number(sec.get("normal_weight", NORMAL_WEIGHT), "normal_weight",
                                       positive=True)
        out["margin"] = _number(sec.get("margin", 0.0), "margin")
        out["damping"] = _number(sec.get("damping", 0.0), "damping", nonneg=True)
        if kind == "wall" and math.hypot(*out["normal"]) == 0:
            raise _expected("normal", "a non-zero vector", sec["normal"])
    elif kind == "viscous":
        out["b"] = _number(sec["b"], "b", nonneg=True)
    return out


def build_surface(spec: dict):
    """The scene callable of a parsed ``wall``/``sphere``/``viscous`` spec (None for ``none``)."""
    kind = spec["type"]
    if kind == "none":
        return None
    if kind == "viscous":
        return Viscous(spec["b"])
    common = {k: spec[k] for k in ("normal_weight", "margin", "damping")}
    if kind == "wall":
        return Wall(spec["point"], spec["normal"], **common)
    return Sphere(spec["center"], spec["radius"], inside=spec.get("inside", False), **common)
