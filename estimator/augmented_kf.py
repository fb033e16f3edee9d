"""Model-based estimator for encoder sensing: an augmented-state extended Kalman filter.

Instead of differentiating quantised angles and feeding the noise to an observer, one filter
estimates z = [θ, θ̇, d] from the encoder angles, with the user's joint torque d = τ_in as a
random-walk state and the device model (M, C, G) and the commanded brake torque τ_a as the process:

    θ_{k+1} = θ + dt θ̇ + ½ dt² a,    θ̇_{k+1} = θ̇ + dt a,    a = M⁻¹ (τ_a + d − C θ̇ − G)
    d_{k+1} = d + w_d,                measurement y = θ + v,  v ~ LSB²/12

The Jacobian F treats M, C (evaluated at the current estimate) as constant over a sample and uses
∂(Cθ̇)/∂θ̇ ≈ C (the Coriolis part is quadratic in θ̇; the error only affects the covariance).
filterpy's ``KalmanFilter`` with the same F, Q, H, R is the reference: the compiled predict/update
here is the same algebra (Joseph-form covariance update), checked equal in the tests, because
filterpy's per-step cost on a 9-state filter is several times the 1 kHz budget (``haptics bench
estimator``).

Noise rule (documented, not tuned per scenario):

* R = LSB²/12 per joint, LSB = 2π / 2^bits (uniform quantisation).
* Torque random walk q_d = (2π f_u τ_u)² [(N·m)²/s]: the user torque may change by its typical size
  τ_u = 0.1 N·m within 1/(2π f_u), f_u = 5 Hz (the paper's fastest input is 3.5 Hz).
* Rate process noise (a_m dt)² per step, a_m [rad/s²]: model mismatch, including the one-step
  prediction's own error while M and C change along fast motion (a_m ≈ 100 rad/s² keeps a constant
  user force within 1 % in free motion at 0.5 m/s; see tests). The defaults of f_u, τ_u and a_m are
  not yet tuned for coarse encoders (issue 8's study).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import mat3
from ._jit import njit
from .dynamics import JointTerms


class AKFState(NamedTuple):
    z: np.ndarray  # (9,) [θ (rad), θ̇ (rad/s), d (N·m)]
    P: np.ndarray  # (9, 9)


def transition(Mi: np.ndarray, c_d: float, dt: float) -> np.ndarray:
    """The filter's F for M⁻¹ (3×3), viscous damping c_d and step dt (numpy reference)."""
    F = np.eye(9)
    F[0:3, 3:6] = dt * np.eye(3)
    F[0:3, 6:9] = 0.5 * dt * dt * Mi
    F[3:6, 6:9] = dt * Mi
    F[3:6, 3:6] = np.eye(3) - dt * c_d * Mi
    return F


@njit
def _kernel(z, P, y, Mi, Cqd, G, tau_a, cd, dt, Q, R):
    """One predict + update; returns new (z, P). Joseph form, as filterpy."""
    n = 9
    # a = M⁻¹ (τ_a + d − C θ̇ − G)
    f = np.empty(3)
    for i in range(3):
        f[i] = tau_a[i] + z[6 + i] - Cqd[i] - G[i]
    a = np.zeros(3)
    for i in range(3):
        for j in range(3):
            a[i] += Mi[i, j] * f[j]
    zp = z.copy()
    for i in range(3):
        zp[i] = z[i] + dt * z[3 + i] + 0.5 * dt * dt * a[i]
        zp[3 + i] = z[3 + i] + dt * a[i]
    F = np.eye(n)
    for i in range(3):
        F[i, 3 + i] = dt
        for j in range(3):
            F[i, 6 + j] = 0.5 * dt * dt * Mi[i, j]
            F[3 + i, 6 + j] = dt * Mi[i, j]
            F[3 + i, 3 + j] -= dt * Mi[i, j] * cd  # viscous damping part of ∂(Cθ̇)/∂θ̇
    Pp = F @ P @ F.T + Q
    # update with H = [I 0 0]
    S = Pp[0:3, 0:3] + R
    Si = np.linalg.inv(S)
    K = np.ascontiguousarray(Pp[:, 0:3]) @ Si
    r = y - zp[0:3]
    zn = zp + K @ r
    IKH = np.eye(n)
    IKH[:, 0:3] -= K
    Pn = IKH @ Pp @ IKH.T + K @ R @ K.T
    return zn, Pn


class AugmentedKF:
    """Joint angle, rate and user-torque estimator from encoder angles (module docstring)."""

    name = "akf"

    def __init__(self, c_d: float, dt: float = 1e-3, bits: int = 14, f_u: float = 5.0,
                 tau_u: float = 0.1, a_m: float = 1.0) -> None:
        if not (dt > 0 and bits > 0 and f_u > 0 and tau_u > 0 and a_m >= 0):
            raise ValueError("AugmentedKF: dt, bits, f_u, tau_u must be > 0 and a_m ≥ 0")
        self.c_d = float(c_d)
        self.dt = float(dt)
        self.bits = int(bits)
        lsb = 2.0 * math.pi / 2.0**bits
        self.R = np.eye(3) * lsb * lsb / 12.0
        self.q_d = (2.0 * math.pi * f_u * tau_u) ** 2
        Q = np.zeros((9, 9))
        Q[3:6, 3:6] = np.eye(3) * (a_m * dt) ** 2  # rate: white acceleration noise over one step
        Q[6:9, 6:9] = np.eye(3) * self.q_d * dt  # torque random walk
        self.Q = Q
        self.gain = self.q_d  # reported as the estimator's tuning knob

    def init(self, terms: JointTerms) -> AKFState:
        z = np.zeros(9)
        z[0:3] = terms.theta
        P = np.diag([self.R[0, 0]] * 3 + [1.0] * 3 + [0.05**2] * 3)  # rest start, |d| ≲ 0.05 N·m
        return AKFState(z, P)

    def step(self, state: AKFState, terms: JointTerms, tau_a: mat3.Vec3, dt: float
             ) -> tuple[AKFState, mat3.Vec3]:
        """(state, τ_in estimate) after this sample's encoder angle ``terms.theta``.

        The observer interface: ``terms`` are evaluated at the measured θ and the previous rate
        estimate (``rate(state)``), which is how ControlStep calls a joint-state estimator."""
        Mi = np.array(mat3.inv(terms.M)).reshape(3, 3)
        z, P = _kernel(state.z, state.P, np.asarray(terms.theta, dtype=float), Mi,
                       np.asarray(terms.Cqd), np.asarray(terms.G), np.asarray(tau_a, dtype=float),
                       self.c_d, dt, self.Q, self.R)
        return AKFState(z, P), (float(z[6]), float(z[7]), float(z[8]))

    @staticmethod
    def rate(state: AKFState) -> mat3.Vec3:
        """The filter's joint-rate estimate θ̇ [rad/s]."""
        z = state.z
        return (float(z[3]), float(z[4]), float(z[5]))
