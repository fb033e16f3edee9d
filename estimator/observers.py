"""Disturbance observers: estimate the user's joint torque τ_in from (θ, θ̇, τ_a).

Both observers share one small interface: ``init(terms) -> state`` and
``step(state, terms, tau_a, dt) -> (state, tau_hat)``, pure functions of immutable tuples.
``tau_a`` is the brake torque the host believes was applied over the last sample interval.

* ``NDO`` — the paper's nonlinear disturbance observer (eqs 2–5), Chen et al. 2000 structure:
  p = c T θ̇, L = c T M⁻¹ with T the lower-triangular ones matrix; gain c in kg·m²/s.
  Continuous error dynamics d(τ̂)/dt = L (τ_in − τ̂). Discretised by **backward (implicit)
  Euler** in z, (I + dt L) z_k = z_{k−1} + dt L u_k: the continuous observer's error poles
  −eig(L) have positive-real-part eigenvalues of L (T + Tᵀ ≻ 0, M ≻ 0), and backward Euler maps
  every such pole inside the unit circle, so the update is stable at 1 kHz for every c > 0
  (forward Euler diverges above c ≈ 0.16 here). Initialised with z = −p so that τ̂(0) = 0.
* ``MomentumObserver`` — De Luca's generalized-momentum observer: p = M θ̇ and
  ṗ = τ_a + τ_in + C_corᵀ θ̇ − G − c_d θ̇ (uses Ṁ = C_cor + C_corᵀ). Residual
  r = K (p − p(0) − ∫(τ_a + C_corᵀθ̇ − G − c_d θ̇ + r) dt) has decoupled first-order dynamics
  ṙ = K (τ_in − r), gain K in 1/s. The model part of the integral uses the trapezoid rule (the
  brake torque is zero-order held, as applied); r is taken implicitly, stable for every K > 0.
* ``MomentumLeadObserver`` — the same observer discretised explicitly, the residual of the last
  samples inside the trapezoid (as Mamedov & Mikhel's ext_observer does it), at K·dt = 1: its
  error dynamics r_k = u_k + ½ r_{k−1} − ½ r_{k−2} (u the interval-averaged input) have the phase
  of a half-sample LEAD at low frequency, which cancels the half-sample lag of the interval average.
  For smoothly varying forces the estimate then has no lag at all (ideal sensing, S2: 0.04° against
  the implicit form's 0.94°); its poles (|z| = 0.71, complex) ring at force steps (S1 magnitude
  0.52 % against 0.12 %). Only at K·dt = 1 do the two cancel, so the gain is that rule, not a knob.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

from . import mat3
from .dynamics import JointTerms


class Observer(Protocol):
    """What ControlStep needs of every estimator of the user's joint torque."""

    name: str
    gain: float

    def init(self, terms: JointTerms) -> tuple: ...

    def step(
        self, state: tuple, terms: JointTerms, tau_a: mat3.Vec3, dt: float
    ) -> tuple[tuple, mat3.Vec3]: ...


# Optional abilities, declared: ControlStep and StillJointGuard look them up once, at construction.
@runtime_checkable
class JointStateEstimator(Protocol):
    """Estimates θ̇ itself from the angles (``estimator.jump_kf``): ControlStep builds no velocity
    filter for it and uses this rate for the rest of the cycle."""

    def rate(self, state: tuple) -> mat3.Vec3: ...


@runtime_checkable
class DirectionDoubt(Protocol):
    """Says which joints' direction of motion it is not sure of; ControlStep has the controller
    release those brakes (``jkf_brake``'s ``SURE_SIGN``)."""

    def sign_doubt(self, state: tuple) -> tuple[bool, bool, bool]: ...


@runtime_checkable
class BrakeAwareEstimator(Protocol):
    """Models the brakes itself: ``tau_a`` holds the brakes' torque MAGNITUDES (it signs them under
    its own rate belief), and it says which joints it takes as held still by their brake
    (StillJointGuard then handles those)."""

    def held(self, state: tuple, tau_a: mat3.Vec3) -> tuple[bool, bool, bool]: ...


@runtime_checkable
class BothBrakeInputs(Protocol):
    """A brake-aware estimator with ``brake_input == "both"`` (``auto``): ControlStep gives it the
    brake magnitudes followed by the signed torques the host expects (6 floats), for its parts
    that do not sign the brakes themselves."""

    brake_input: str


@runtime_checkable
class ForceConfidence(Protocol):
    """Says how sure it is (``auto``): ``force_std(state, J, held, tau_a)`` is the standard deviation
    of each component of F̂ [N] at the pose's Jacobian ``J`` (flat), with the joints the still-joint
    guard took as ``held`` (or None) and the brake input ``tau_a`` of the cycle."""

    def force_std(self, state: tuple, J: mat3.Mat3, held: tuple[bool, bool, bool] | None = None,
                  tau_a: tuple | None = None) -> mat3.Vec3: ...


class NDOState(NamedTuple):
    z: mat3.Vec3


def _p_ndo(c: float, qd: mat3.Vec3) -> mat3.Vec3:
    return (c * qd[0], c * (qd[0] + qd[1]), c * (qd[0] + qd[1] + qd[2]))


class NDO:
    """Nonlinear disturbance observer of the paper, gain c [kg·m²/s]."""

    name = "ndo"

    def __init__(self, gain: float) -> None:
        if not gain > 0.0:
            raise ValueError(f"NDO gain c must be > 0 kg·m²/s, got {gain}")
        self.gain = float(gain)

    def init(self, terms: JointTerms) -> NDOState:
        p = _p_ndo(self.gain, terms.theta_dot)
        return NDOState((-p[0], -p[1], -p[2]))

    def step(
        self, state: NDOState, terms: JointTerms, tau_a: mat3.Vec3, dt: float
    ) -> tuple[NDOState, mat3.Vec3]:
        c = self.gain
        p = _p_ndo(c, terms.theta_dot)
        Mi = mat3.inv(terms.M)
        # L = c T M⁻¹: row i of T M⁻¹ is the sum of the first i+1 rows of M⁻¹
        r0 = Mi[0:3]
        r1 = (r0[0] + Mi[3], r0[1] + Mi[4], r0[2] + Mi[5])
        r2 = (r1[0] + Mi[6], r1[1] + Mi[7], r1[2] + Mi[8])
        L = tuple(c * v for v in (*r0, *r1, *r2))
        u = (
            terms.Cqd[0] + terms.G[0] - tau_a[0] - p[0],
            terms.Cqd[1] + terms.G[1] - tau_a[1] - p[1],
            terms.Cqd[2] + terms.G[2] - tau_a[2] - p[2],
        )
        Lu = mat3.matvec(L, u)
        z = state.z
        rhs = (z[0] + dt * Lu[0], z[1] + dt * Lu[1], z[2] + dt * Lu[2])
        A = mat3.add_diag(mat3.scale(L, dt), 1.0)
        zn = mat3.solve(A, rhs)
        return NDOState(zn), (zn[0] + p[0], zn[1] + p[1], zn[2] + p[2])


class MomentumState(NamedTuple):
    S: mat3.Vec3  # p(0) + ∫(β + r) dt
    r: mat3.Vec3
    beta_model: mat3.Vec3  # C_corᵀθ̇ − G − c_d θ̇ at the previous sample


class MomentumObserver:
    """De Luca generalized-momentum observer, gain K [1/s]."""

    name = "momentum"

    def __init__(self, gain: float, c_d: float) -> None:
        if not gain > 0.0:
            raise ValueError(f"momentum observer gain K must be > 0 1/s, got {gain}")
        self.gain = float(gain)
        self.c_d = float(c_d)

    def _beta(self, terms: JointTerms) -> mat3.Vec3:
        b, G, qd, cd = terms.CcorT_qd, terms.G, terms.theta_dot, self.c_d
        return (b[0] - G[0] - cd * qd[0], b[1] - G[1] - cd * qd[1], b[2] - G[2] - cd * qd[2])

    def init(self, terms: JointTerms) -> MomentumState:
        return MomentumState(mat3.matvec(terms.M, terms.theta_dot), (0.0, 0.0, 0.0),
                             self._beta(terms))

    def step(
        self, state: MomentumState, terms: JointTerms, tau_a: mat3.Vec3, dt: float
    ) -> tuple[MomentumState, mat3.Vec3]:
        K = self.gain
        p = mat3.matvec(terms.M, terms.theta_dot)
        bm = self._beta(terms)
        bp = state.beta_model
        inc = (
            dt * (tau_a[0] + 0.5 * (bm[0] + bp[0])),
            dt * (tau_a[1] + 0.5 * (bm[1] + bp[1])),
            dt * (tau_a[2] + 0.5 * (bm[2] + bp[2])),
        )
        S = state.S
        k = K / (1.0 + K * dt)
        r = (
            k * (p[0] - S[0] - inc[0]),
            k * (p[1] - S[1] - inc[1]),
            k * (p[2] - S[2] - inc[2]),
        )
        Sn = (S[0] + inc[0] + dt * r[0], S[1] + inc[1] + dt * r[1], S[2] + inc[2] + dt * r[2])
        return MomentumState(Sn, r, bm), r


class LeadState(NamedTuple):
    S: mat3.Vec3  # p(0) + trapezoid integral of (τ_a + β + r)
    r: mat3.Vec3
    prev: mat3.Vec3  # τ_a + β + r of the previous sample (the trapezoid's left end)


class MomentumLeadObserver(MomentumObserver):
    """De Luca's observer, explicit in r, at K·dt = 1: no lag for smooth forces (module docstring)."""

    name = "momentum_lead"

    def __init__(self, dt: float, c_d: float) -> None:
        super().__init__(1.0 / dt, c_d)
        self.dt = float(dt)

    def init(self, terms: JointTerms) -> LeadState:
        b = self._beta(terms)
        return LeadState(mat3.matvec(terms.M, terms.theta_dot), (0.0, 0.0, 0.0), b)

    def step(self, state: LeadState, terms: JointTerms, tau_a: mat3.Vec3, dt: float
             ) -> tuple[LeadState, mat3.Vec3]:
        # K·dt = 1 on the step's own interval (after a lost frame the interval is 2 dt)
        K = 1.0 / dt
        p = mat3.matvec(terms.M, terms.theta_dot)
        b, r0, prev, S0 = self._beta(terms), state.r, state.prev, state.S
        cur = (tau_a[0] + b[0] + r0[0], tau_a[1] + b[1] + r0[1], tau_a[2] + b[2] + r0[2])
        S = (S0[0] + 0.5 * dt * (cur[0] + prev[0]), S0[1] + 0.5 * dt * (cur[1] + prev[1]),
             S0[2] + 0.5 * dt * (cur[2] + prev[2]))
        r = (K * (p[0] - S[0]), K * (p[1] - S[1]), K * (p[2] - S[2]))
        return LeadState(S, r, cur), r


def make_observer(kind: str, gain: float, c_d: float) -> Observer:
    """Observer by name: ``ndo`` (gain c [kg·m²/s]) or ``momentum`` (gain K [1/s])."""
    if kind == "ndo":
        return NDO(gain)
    if kind == "momentum":
        return MomentumObserver(gain, c_d)
    raise ValueError(f"unknown observer {kind!r}: expected 'ndo' or 'momentum'")


class GuardState(NamedTuple):
    inner: tuple
    hist: tuple  # per joint: the last HISTORY estimates while it moved (newest last)
    still_for: tuple[int, int, int]  # samples each joint has been still


class StillJointGuard:
    """Wrap an observer for joints held still by their brake (stick), where τ_in is unobservable.

    A still joint's brake supplies an unknown holding torque λ_i with |λ_i| ≤ u_i (u_i the
    commanded magnitude), so only the sum s_i = τ_in,i + λ_i is observable: the inner observer is
    fed τ_a,i = 0 for still joints and estimates s_i. The output for a still joint is the last
    moving estimate extrapolated linearly (slope over the last ``window`` samples: short, so the
    curvature of a smooth force biases it little), clipped to the feasible
    interval [s_i − u_i, s_i + u_i]. The other joints are untouched (exactly, for the decoupled
    momentum observer). With the brakes released (u = 0) the guard changes nothing.

    Still means |θ̇_i| ≤ ``eps`` with the brake on — or, for an inner estimator with
    ``held(state, tau_a)`` that is given the brake magnitudes and signs them itself (``jkf_brake``),
    the joints it says are held.
    """

    HISTORY = 6

    def __init__(self, inner: Observer, eps: float = 2e-3, window: int = 2) -> None:
        if not 1 <= window < self.HISTORY:
            raise ValueError(f"window must be in 1..{self.HISTORY - 1}, got {window}")
        self.inner = inner
        self.name = inner.name
        self.gain = inner.gain
        self.eps = float(eps)
        self.window = int(window)
        #: an inner estimator that models the brakes' sign itself says which joints are held
        self._held = inner.held if isinstance(inner, BrakeAwareEstimator) else None
        self._doubt = inner.sign_doubt if isinstance(inner, DirectionDoubt) else None

    def init(self, terms: JointTerms) -> GuardState:
        z = (0.0,) * self.HISTORY
        return GuardState(self.inner.init(terms), (z, z, z), (0, 0, 0))

    def rate(self, state: GuardState) -> mat3.Vec3:
        """The inner joint-state estimator's rate estimate (see ControlStep)."""
        return self.inner.rate(state.inner)

    def sign_doubt(self, state: GuardState) -> tuple[bool, bool, bool] | None:
        """The inner estimator's joints of doubtful direction, if it says (``jkf_brake``)."""
        return self._doubt(state.inner) if self._doubt is not None else None

    def step(self, state: GuardState, terms: JointTerms, tau_a: mat3.Vec3, dt: float
             ) -> tuple[GuardState, mat3.Vec3]:
        qd = terms.theta_dot
        own = self._held(state.inner, tau_a) if self._held is not None else None
        still = (list(own) if own is not None else
                 [abs(qd[i]) <= self.eps and tau_a[i] != 0.0 for i in range(3)])
        # (a 6-tuple for an estimator that takes both the magnitudes and the signed torques)
        fed = tuple(0.0 if still[i % 3] else v for i, v in enumerate(tau_a))
        inner, s = self.inner.step(state.inner, terms, fed, dt)
        out, hist, count = [], [], []
        w = self.window
        for i in range(3):
            h = state.hist[i]
            if still[i]:
                n = state.still_for[i] + 1
                prior = h[-1] + (h[-1] - h[-1 - w]) / w * n
                u = abs(tau_a[i])
                out.append(min(max(prior, s[i] - u), s[i] + u))
                hist.append(h)
                count.append(n)
            else:
                out.append(s[i])
                hist.append(h[1:] + (s[i],))
                count.append(0)
        return GuardState(inner, tuple(hist), tuple(count)), (out[0], out[1], out[2])
