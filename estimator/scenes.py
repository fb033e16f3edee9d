"""Scenes: desired-force sources for the force-approximation controller.

A scene is a pure function ``scene(t, x, ẋ, F_user) -> Target(F_d, S)`` of time [s], handle
pose [m], handle velocity [m/s] and user force on the handle [N] (estimated or true). ``F_d`` is
the desired device force on the hand [N]; ``S`` is the weight square root for the controller's
least squares (``ForceApproximation(..., S)``), None for unweighted. No state, no I/O.

Surface scenes (wall, sphere) follow the principle of the paper's introduction: in contact and
pushed into the surface (n·F_user < 0), cancel the normal component of the net force,
F_d = −(n·F_user) n, with the normal error weighted ``normal_weight`` times the tangential one,
so the handle slides along the surface without penetrating; otherwise F_d = 0 (brakes off).
An optional normal ``damping`` also brakes inward motion in contact.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from . import mat3
from .force_approx import NORMAL_WEIGHT, surface_weight
from .mat3 import ZERO3


class Target(NamedTuple):
    F_d: mat3.Vec3  # desired device force on the hand [N]
    S: mat3.Mat3 | None  # weight square root (W = SᵀS), None: unweighted


RELEASE = Target(ZERO3, None)


def _unit(v, what: str) -> mat3.Vec3:
    if len(v) != 3:
        raise ValueError(f"{what} must have 3 components, got {v!r}")
    n = math.sqrt(sum(float(c) * float(c) for c in v))
    if not (n > 0 and math.isfinite(n)):
        raise ValueError(f"{what} must be a finite non-zero vector, got {v!r}")
    return (float(v[0]) / n, float(v[1]) / n, float(v[2]) / n)


def _vec3(v, what: str) -> mat3.Vec3:
    if len(v) != 3 or not all(math.isfinite(float(c)) for c in v):
        raise ValueError(f"{what} must be 3 finite numbers, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def surface_target(n: mat3.Vec3, F_user: mat3.Vec3, xdot: mat3.Vec3, in_contact: bool,
                   S: mat3.Mat3, damping: float = 0.0) -> Target:
    """Normal cancellation for a unit outward normal n (see module docstring).

    In contact, F_d = (max(0, −n·F_user) + b max(0, −n·ẋ)) n: the user's push into the surface
    is cancelled and, with ``damping`` b > 0 [N·s/m], inward motion is braked too (the momentum
    the handle arrives with would otherwise carry it into the surface).
    """
    if not in_contact:
        return RELEASE
    mag = max(0.0, -mat3.dot(n, F_user))
    if damping > 0.0:
        mag += damping * max(0.0, -mat3.dot(n, xdot))
    if not mag > 0.0:
        return RELEASE
    return Target((mag * n[0], mag * n[1], mag * n[2]), S)


def _check_common(scene) -> None:
    if not math.isfinite(scene.margin):
        raise ValueError(f"{type(scene).__name__} margin must be finite [m], got {scene.margin!r}")
    if not (scene.damping >= 0 and math.isfinite(scene.damping)):
        raise ValueError(f"{type(scene).__name__} damping must be finite and ≥ 0 N·s/m, "
                         f"got {scene.damping!r}")


@dataclass(frozen=True)
class ProfileScene:
    """A desired force of time only, e.g. a paper scenario's ``Scenario.desired`` (Profile3)."""

    profile: Callable[[float], mat3.Vec3]

    def __call__(self, t: float, x: mat3.Vec3, xdot: mat3.Vec3, F_user: mat3.Vec3) -> Target:
        return Target(tuple(map(float, self.profile(t))), None)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Wall:
    """Virtual half-space wall through ``point`` [m] with outward ``normal`` (free side).

    The handle is in contact when n·(x − point) ≤ margin [m] (n·(x − p0) < 0 is inside).
    ``damping`` [N·s/m] also brakes inward motion in contact (``surface_target``).
    """

    point: mat3.Vec3
    normal: mat3.Vec3
    normal_weight: float = NORMAL_WEIGHT
    margin: float = 0.0
    damping: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _vec3(self.point, "wall point"))
        object.__setattr__(self, "normal", _unit(self.normal, "wall normal"))
        _check_common(self)
        object.__setattr__(self, "_S", surface_weight(self.normal, self.normal_weight))

    def distance(self, x: mat3.Vec3) -> float:
        """Signed distance to the wall [m], < 0 inside."""
        p, n = self.point, self.normal
        return n[0] * (x[0] - p[0]) + n[1] * (x[1] - p[1]) + n[2] * (x[2] - p[2])

    def __call__(self, t: float, x: mat3.Vec3, xdot: mat3.Vec3, F_user: mat3.Vec3) -> Target:
        return surface_target(self.normal, F_user, xdot, self.distance(x) <= self.margin,
                              self._S, self.damping)  # type: ignore[attr-defined]


@dataclass(frozen=True)
class Sphere:
    """Spherical surface, centre [m], radius [m].

    ``inside=False``: a solid ball, the handle stays outside (normal (x − c)/|x − c|).
    ``inside=True``: a spherical cavity, the handle stays inside (normal (c − x)/|x − c|).
    At the exact centre the normal is undefined and the brakes are released.
    """

    center: mat3.Vec3
    radius: float
    inside: bool = False
    normal_weight: float = NORMAL_WEIGHT
    margin: float = 0.0
    damping: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec3(self.center, "sphere centre"))
        if not (self.radius > 0 and math.isfinite(self.radius)):
            raise ValueError(f"sphere radius must be a finite number > 0 m, got {self.radius!r}")
        _check_common(self)
        surface_weight((0.0, 0.0, 1.0), self.normal_weight)  # validates the weight

    def normal_distance(self, x: mat3.Vec3) -> tuple[mat3.Vec3 | None, float]:
        """(outward unit normal of the free side or None, signed distance [m], < 0 inside)."""
        c = self.center
        d = (x[0] - c[0], x[1] - c[1], x[2] - c[2])
        r = mat3.norm(d)
        if r == 0.0:
            return None, (-self.radius if not self.inside else self.radius)
        u = (d[0] / r, d[1] / r, d[2] / r)
        if self.inside:
            return (-u[0], -u[1], -u[2]), self.radius - r
        return u, r - self.radius

    def __call__(self, t: float, x: mat3.Vec3, xdot: mat3.Vec3, F_user: mat3.Vec3) -> Target:
        n, dist = self.normal_distance(x)
        if n is None or dist > self.margin:
            return RELEASE
        return surface_target(n, F_user, xdot, True, surface_weight(n, self.normal_weight),
                              self.damping)


@dataclass(frozen=True)
class Viscous:
    """Viscous field F_d = −b ẋ, b [N·s/m] ≥ 0."""

    b: float

    def __post_init__(self) -> None:
        if not (self.b >= 0 and math.isfinite(self.b)):
            raise ValueError(f"viscous coefficient must be finite and ≥ 0 N·s/m, got {self.b!r}")

    def __call__(self, t: float, x: mat3.Vec3, xdot: mat3.Vec3, F_user: mat3.Vec3) -> Target:
        b = self.b
        return Target((-b * xdot[0], -b * xdot[1], -b * xdot[2]), None)
