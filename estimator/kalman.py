"""Joint-rate estimation from quantised encoder angles: a constant-velocity Kalman filter per joint.

Model (per joint, state x = [θ, θ̇], measurement z = θ + v):

* process: **continuous white-noise acceleration** of spectral density ``q`` [rad²/s³],
  θ̈ = w(t), E[w(t)w(s)] = q·δ(t−s), discretised exactly over a period T::

      F = [[1, T], [0, 1]],   Q = q·[[T³/3, T²/2], [T²/2, T]]

  (filterpy's ``Q_continuous_white_noise(2, T, q)`` — *not* ``Q_discrete_white_noise``, the
  piecewise-constant acceleration model var·[[T⁴/4, T³/2], [T³/2, T²]], whose gains for the same
  number are several times smaller);
* measurement: uniform quantisation noise of one encoder count, R = LSB²/12 [rad²],
  LSB = 2π / 2^bits.

``q`` is tuned once per encoder resolution by one rule, not per scenario (:data:`TUNED_Q`;
reproduce with ``haptics bench kalman --tune --bits 12,14,16,24``): the q that minimises the
*relative* RMS joint-rate error RMS(θ̂̇ − θ̇)/RMS(θ̇), averaged over the six paper scenarios so that
slow and fast motions count equally, on the true joint trajectories of ideal-sensing runs sensed
through the staggered encoder and the host decode of ``estimator.sensing``. Measured: 14 bits
q = 3.7 (mean relative error 5.1 %; 5.3 % at q = 2 or 7), 12 bits 7.6 (8.9 %), 16 bits 2.5
(2.7 %); at 24 bits the cost is flat for q ≥ 1e5 (0.70 %, the sample-delay floor of any
causal estimate) and the search's bound 1e7 is kept. (The pooled *absolute* RMS would pick
q ≈ 30, set by the fast scenarios; it doubles the slow scenarios' rate error and the observers'
force error.)

The encoder reports angles modulo one revolution, wrapped to [−π, π): the innovation is wrapped
to (−π, π] (``math.remainder``), so the filter's own θ stays continuous through the wrap.

:class:`KalmanVelocity` is the hot-path form: the same predict / Joseph-form update as
``filterpy.kalman.KalmanFilter``, written out for the 2-state, scalar-measurement case in plain
floats: filterpy costs 53–76 µs per 1 kHz cycle for three joints (p50; p99 190–280 µs, which
alone breaks the 200 µs cycle budget), this form 1.5–2.3 µs (``haptics bench kalman``).
:class:`FilterpyVelocity` is filterpy itself behind the same interface: the reference the tests
compare against.
"""

from __future__ import annotations

import math

from .mat3 import Vec3

TWO_PI = 2.0 * math.pi

#: q [rad²/s³] per encoder resolution [bits/rev], from the rule in the module docstring
TUNED_Q: dict[int, float] = {12: 7.6, 14: 3.7, 16: 2.5, 24: 1e7}

#: per joint (θ [rad], θ̇ [rad/s], P11, P12, P22); the filter state is three of them
JointState = tuple[float, float, float, float, float]
State = tuple[JointState, JointState, JointState]


def lsb(bits: int) -> float:
    """One encoder count [rad]."""
    return TWO_PI / (1 << bits)


def tuned_q(bits: int) -> float:
    """Process-noise density for a ``bits``-per-revolution encoder.

    The tuned resolutions come from :data:`TUNED_Q`; other resolutions are interpolated
    log-linearly between the two nearest tuned ones (an approximation, not the rule: run the
    rule for a resolution you use).
    """
    _check_bits(bits)
    if bits in TUNED_Q:
        return TUNED_Q[bits]
    ks = sorted(TUNED_Q)
    i = min(max(sum(k < bits for k in ks), 1), len(ks) - 1)  # bracketing pair (or nearest end pair)
    lo, hi = ks[i - 1], ks[i]
    slope = (math.log(TUNED_Q[hi]) - math.log(TUNED_Q[lo])) / (hi - lo)
    return math.exp(math.log(TUNED_Q[lo]) + slope * (bits - lo))


def process_noise(q: float, T: float) -> tuple[float, float, float]:
    """(Q11, Q12, Q22) of the continuous white-noise acceleration model over T [s]."""
    return q * T**3 / 3.0, q * T**2 / 2.0, q * T


def _check_bits(bits: int) -> None:
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 32:
        raise ValueError(f"encoder resolution must be an integer 1..32 bits/rev, got {bits!r}")


def _joint_step(s: JointState, z: float, T: float, Q11: float, Q12: float, Q22: float,
                R: float) -> JointState:
    th, w, p11, p12, p22 = s
    # predict: x = F x, P = F P Fᵀ + Q
    th = th + T * w
    p11, p12, p22 = p11 + T * (2.0 * p12 + T * p22) + Q11, p12 + T * p22 + Q12, p22 + Q22
    # update with the innovation wrapped to one revolution
    y = math.remainder(z - th, TWO_PI)
    S = p11 + R
    k1, k2 = p11 / S, p12 / S
    a = 1.0 - k1
    # Joseph form (I−KH) P (I−KH)ᵀ + K R Kᵀ, as filterpy, written out for H = [1, 0]
    return (th + k1 * y, w + k2 * y,
            a * a * p11 + k1 * k1 * R,
            a * (p12 - k2 * p11) + k1 * k2 * R,
            k2 * (k2 * p11 - 2.0 * p12) + p22 + k2 * k2 * R)


class KalmanVelocity:
    """Three independent constant-velocity Kalman filters on the decoded encoder angles.

    ``KalmanVelocity(dt, bits, q=None, r=None, p0_rate=1.0)``: ``q`` defaults to
    :func:`tuned_q` (bits), ``r`` to LSB²/12; the initial covariance is diag(r, p0_rate)
    [rad², (rad/s)²] around θ̂ = first angle, θ̂̇ = 0. States are tuples (immutable).
    """

    def __init__(self, dt: float = 1e-3, bits: int = 14, q: float | None = None,
                 r: float | None = None, p0_rate: float = 1.0) -> None:
        _check_bits(bits)
        if not dt > 0:
            raise ValueError(f"sample period dt must be > 0 s, got {dt!r}")
        self.dt = float(dt)
        self.bits = bits
        self.q = tuned_q(bits) if q is None else float(q)
        self.r = lsb(bits) ** 2 / 12.0 if r is None else float(r)
        if not self.q > 0 or not self.r > 0:
            raise ValueError(f"q and r must be > 0 (got q={self.q!r}, r={self.r!r})")
        if not p0_rate >= 0:
            raise ValueError(f"p0_rate must be ≥ 0 (rad/s)², got {p0_rate!r}")
        self.p0_rate = float(p0_rate)
        self._Q = process_noise(self.q, self.dt)

    def __repr__(self) -> str:
        return f"KalmanVelocity(dt={self.dt}, bits={self.bits}, q={self.q:g}, r={self.r:.3g})"

    def init(self, theta: Vec3) -> State:
        r, p = self.r, self.p0_rate
        return tuple((float(t), 0.0, r, 0.0, p) for t in theta)  # type: ignore[return-value]

    def step(self, state: State, theta: Vec3, dt: float) -> tuple[State, Vec3]:
        """One predict (over ``dt`` [s]) + update with the angles ``theta`` [rad]."""
        if dt == self.dt:
            Q11, Q12, Q22 = self._Q
        elif dt > 0:  # a late or missing frame: predict over the real interval
            Q11, Q12, Q22 = process_noise(self.q, dt)
        else:
            raise ValueError(f"velocity filter: dt must be > 0 s, got {dt!r}")
        R = self.r
        a = _joint_step(state[0], theta[0], dt, Q11, Q12, Q22, R)
        b = _joint_step(state[1], theta[1], dt, Q11, Q12, Q22, R)
        c = _joint_step(state[2], theta[2], dt, Q11, Q12, Q22, R)
        return (a, b, c), (a[1], b[1], c[1])


class FilterpyVelocity:
    """The reference: three ``filterpy.kalman.KalmanFilter`` objects, same model and interface.

    Slow (numpy per call) and its state is the mutable filter objects themselves; for tests and
    benchmarks, not for the 1 kHz loop.
    """

    def __init__(self, dt: float = 1e-3, bits: int = 14, q: float | None = None,
                 r: float | None = None, p0_rate: float = 1.0) -> None:
        self.spec = KalmanVelocity(dt, bits, q, r, p0_rate)  # validation and defaults

    def init(self, theta: Vec3) -> tuple:
        import numpy as np
        from filterpy.common import Q_continuous_white_noise
        from filterpy.kalman import KalmanFilter

        s = self.spec
        kfs = []
        for t in theta:
            kf = KalmanFilter(dim_x=2, dim_z=1)
            kf.x = np.array([[float(t)], [0.0]])
            kf.P = np.diag([s.r, s.p0_rate])
            kf.F = np.array([[1.0, s.dt], [0.0, 1.0]])
            kf.H = np.array([[1.0, 0.0]])
            kf.R = np.array([[s.r]])
            kf.Q = Q_continuous_white_noise(dim=2, dt=s.dt, spectral_density=s.q)
            kfs.append(kf)
        return tuple(kfs)

    def step(self, state: tuple, theta: Vec3, dt: float) -> tuple[tuple, Vec3]:
        import numpy as np
        from filterpy.common import Q_continuous_white_noise

        s = self.spec
        out = []
        for kf, z in zip(state, theta, strict=True):
            if dt == s.dt:
                kf.predict()
            else:
                kf.predict(F=np.array([[1.0, dt], [0.0, 1.0]]),
                           Q=Q_continuous_white_noise(dim=2, dt=dt, spectral_density=s.q))
            # unwrap the measurement next to the prediction (the encoder reports mod 2π)
            pred = float(kf.x[0, 0])
            kf.update(pred + math.remainder(z - pred, TWO_PI))
            out.append(float(kf.x[1, 0]))
        return state, (out[0], out[1], out[2])
