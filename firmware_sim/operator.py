"""The operator's hand: a force profile plus an optional spring–damper to a rest point.

The true user force — what a handle force sensor would read and what the metrics compare
against — is the total force the hand exerts: profile(t) − K (x − x_rest) − B ẋ.
"""

from __future__ import annotations

from collections.abc import Callable

from estimator import mat3


class Operator:
    def __init__(
        self,
        profile: Callable[[float], mat3.Vec3],
        stiffness: float = 0.0,
        damping: float = 0.0,
        rest: mat3.Vec3 = (0.0, 0.0, 0.110),
    ) -> None:
        self.profile = profile
        self.K = float(stiffness)
        self.B = float(damping)
        self.rest = tuple(map(float, rest))

    def force(self, t: float, x: mat3.Vec3, xdot: mat3.Vec3) -> mat3.Vec3:
        """Total force of the hand on the handle [N]."""
        f = self.profile(t)
        K, B, r = self.K, self.B, self.rest
        if K == 0.0 and B == 0.0:
            return f
        return (
            f[0] - K * (x[0] - r[0]) - B * xdot[0],
            f[1] - K * (x[1] - r[1]) - B * xdot[1],
            f[2] - K * (x[2] - r[2]) - B * xdot[2],
        )

    __call__ = force
