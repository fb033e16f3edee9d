"""``auto``, the IMM filter over the jump-KF rules (estimator/imm.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import IMMEstimator, KalmanFilter

from estimator.dynamics import Dynamics
from estimator.force_approx import STILL_EPS
from estimator.imm import AutoIMM, IMMConfig
from estimator.jump_kf import RULES
from estimator.kinematics import Kinematics
from estimator.params import PAPER
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.offline import run_scenario, scenario_params

P0 = PAPER.without_gravity()
S = paper_scenarios()
DT = 1e-3


# ------------------------------------------------------------------------------------------------
# the reference: filterpy's IMMEstimator on the same three modes, GLR off


def _drive(n: int, bits: int = 14, seed: int = 3):
    """Model terms and angle readings along a smooth handle path near home, and brake magnitudes
    that switch on and off (all three modes see brakes, still joints and sign changes)."""
    kin = Kinematics(P0)
    dyn = Dynamics(P0, kin)
    rng = np.random.default_rng(seed)
    lsb = 2 * math.pi / 2**bits
    out = []
    u = (0.0, 0.0, 0.0)
    for k in range(n + 1):
        t = k * DT
        w = 2 * math.pi * 2.0
        x = (0.012 * math.sin(w * t), 0.008 * math.cos(0.7 * w * t), 0.110 + 0.006 * math.sin(1.3 * w * t))
        xd = (0.012 * w * math.cos(w * t), -0.008 * 0.7 * w * math.sin(0.7 * w * t),
              0.006 * 1.3 * w * math.cos(1.3 * w * t))
        th = kin.theta(*x)
        J = kin.jacobian_flat(x)
        qd = tuple(np.array(J).reshape(3, 3) @ np.array(xd))
        y = tuple((math.floor(a / lsb) + 0.5) * lsb for a in th)
        terms = dyn.terms(y, qd, x, J)
        if k % 25 == 0:  # brakes: some off, some on, some small
            u = tuple(float(v) for v in rng.choice((0.0, 0.002, 0.03, 0.08), size=3))
        out.append((terms, u))
    return out


class _ModeKF(KalmanFilter):
    """One mode as a linear-per-step filterpy filter in the common coordinates [θ, θ̇, τ, τ̇]
    (joint torque τ; jkf's force F is held as τ = J⁻ᵀF at the pose of the next mixing). Before
    each predict the caller sets the step's Jacobian ``F`` and ``Q``; ``predict`` then adds what
    depends on the mixed prior: the brake torque belief of a brake-aware mode (its mean as input,
    its variance in Q) and the mean's input (the Jacobian has −dt c_d M⁻¹ on θ̇, the mean does not:
    ControlStep's C θ̇ already holds the damping)."""

    def __init__(self, brakes: bool):
        super().__init__(dim_x=12, dim_z=3)
        self.brakes = brakes
        self.H = np.hstack([np.eye(3), np.zeros((3, 9))])

    def set_step(self, Fm, Q, Mi, f0, tau_signed, u):
        self.F, self._Q0, self._Mi, self._f0, self._signed, self._u = Fm, Q, Mi, f0, tau_signed, u

    def predict(self, u=None, B=None, F=None, Q=None):
        Mi, x = self._Mi, self.x
        Q = self._Q0.copy()
        if self.brakes:
            tb = np.empty(3)
            var = np.empty(3)
            for i in range(3):
                e = math.erf(x[3 + i] / math.sqrt(2.0 * max(self.P[3 + i, 3 + i], 1e-30)))
                tb[i] = -self._u[i] * e
                var[i] = self._u[i] ** 2 * (1 - e * e)
            Gm = np.vstack([0.5 * DT * DT * Mi, DT * Mi])
            Q[:6, :6] += Gm @ np.diag(var) @ Gm.T
        else:
            tb = np.asarray(self._signed)
        a0 = Mi @ (tb + self._f0)
        b = np.zeros(12)
        b[0:3] = 0.5 * DT * DT * a0
        b[3:6] = DT * a0 + DT * P0.c_d * Mi @ x[3:6]  # cancels the Jacobian's damping in the mean
        self.Q = Q
        super().predict(u=b, B=np.eye(12))


def _jacobian(Mi, order: int) -> np.ndarray:
    F = np.eye(12)
    F[0:3, 3:6] = DT * np.eye(3)
    F[0:3, 6:9] = 0.5 * DT * DT * Mi
    F[3:6, 6:9] = DT * Mi
    F[3:6, 3:6] -= DT * P0.c_d * Mi
    if order == 2:
        F[6:9, 9:12] = DT * np.eye(3)
    else:  # jkf: a force random walk, no rate
        F[9:12, 9:12] = 0.0
    return F


def _to_common(z, P, task: bool, B):
    """A mode's native (z, P) in the common coordinates (τ = B F for jkf, τ̇ = 0)."""
    n = z.shape[0]
    T = np.zeros((12, n))
    T[:6, :6] = np.eye(6)
    T[6:9, 6:9] = B if task else np.eye(3)
    if n == 12:
        T[9:12, 9:12] = np.eye(3)
    return T @ z, T @ P @ T.T


def test_equals_filterpy_imm_on_the_three_modes_with_the_jump_correction_off():
    modes = tuple(RULES[m](P0.c_d, 14, DT) for m in ("jkf", "jkf_rate", "jkf_brake"))
    for m in modes:
        m.threshold = math.inf  # no GLR correction: the modes are plain Kalman filters
    cfg = IMMConfig(leave=(0.03, 0.05, 0.08), mu0=(0.5, 0.3, 0.2))
    imm = AutoIMM(P0.c_d, 14, DT, config=cfg, modes=modes)
    data = _drive(400)
    terms0 = data[0][0]
    st = imm.init(terms0)
    kfs = [_ModeKF(m.brakes_in_model) for m in modes]
    B_prev = np.array(data[1][0].Jinv).reshape(3, 3).T  # the pose of the first mixing
    for kf, m in zip(kfs, modes, strict=True):
        s0 = m.init(terms0)
        kf.x, kf.P = _to_common(s0.z, s0.P, m.space == "task", B_prev)
        kf.R = m.R.copy()
    ref = IMMEstimator(kfs, np.array(cfg.mu0), imm.Pi)
    rate_prev = np.zeros(3)
    for k in range(1, len(data)):
        terms, u = data[k]
        B = np.array(terms.Jinv).reshape(3, 3).T  # τ = J⁻ᵀ F at this step's pose
        Mi = np.linalg.inv(np.array(terms.M).reshape(3, 3))
        for kf, m in zip(kfs, modes, strict=True):
            if m.space == "task":  # jkf's τ re-expressed at this pose (its F is what it holds)
                T = np.eye(12)
                T[6:9, 6:9] = B @ np.linalg.inv(B_prev)
                kf.x, kf.P = T @ kf.x, T @ kf.P @ T.T
            Q = m.Q.copy() if m.n == 12 else np.zeros((12, 12))
            if m.n == 9:
                Q[:6, :6] = m.Q[:6, :6]
                Q[6:9, 6:9] = B @ m.Q[6:9, 6:9] @ B.T
            signed = np.array([(-u[i] if rate_prev[i] > 0 else u[i]) if abs(rate_prev[i]) > STILL_EPS
                               else 0.0 for i in range(3)])
            f0 = -np.array(terms.Cqd) - np.array(terms.G)
            kf.set_step(_jacobian(Mi, m.order), Q, Mi, f0, signed, u)
        B_prev = B
        ref.predict()
        ref.update(np.array(terms.theta))
        st, tau = imm.step(st, terms, u, DT)
        rate_prev = ref.x[3:6].copy()
        np.testing.assert_allclose(imm.probabilities(st), ref.mu, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(tau, ref.x[6:9], rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(st.rate, ref.x[3:6], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(np.array(st.cov).reshape(3, 3), ref.P[6:9, 6:9], rtol=1e-7, atol=1e-16)
        for j, m in enumerate(modes):
            z, P = imm.mode_state(st, j)
            zc, Pc = _to_common(z, P, m.space == "task", B)
            np.testing.assert_allclose(zc, kfs[j].x, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(Pc, kfs[j].P, rtol=1e-7, atol=1e-14)

    assert imm.jumps(st).sum() == 0
    mu = imm.probabilities(st)
    assert 0.0 < mu.min() and mu.max() < 1.0  # the run moved the probabilities (no trivial pass)


# ------------------------------------------------------------------------------------------------
# with one mode, auto is that rule


@pytest.mark.parametrize("mode", ["jkf", "jkf_rate", "jkf_brake"])
@pytest.mark.parametrize("sid,comp", [(1, False), (4, False), (6, True)])
def test_with_one_mode_it_is_that_rule(mode, sid, comp):
    scn = S[sid]
    sens = Sensing("encoder_kalman", 14)
    p = scenario_params(scn)
    one = AutoIMM(p.c_d, 14, scn.dt, config=IMMConfig(modes=(mode,), leave=(0.0,)))
    a = run_scenario(scn, "auto", observer=one, sensing=sens, compensated=comp)
    b = run_scenario(scn, mode, sensing=sens, compensated=comp)
    scale = np.abs(b.F_hat).max()
    assert np.abs(a.F_hat - b.F_hat).max() <= 1e-12 * scale
    assert np.abs(a.tau_cmd - b.tau_cmd).max() <= 1e-12 * max(np.abs(b.tau_cmd).max(), 1e-3)


def test_rejects_bad_configurations():
    with pytest.raises(ValueError, match="leave"):
        AutoIMM(P0.c_d, 14, config=IMMConfig(leave=(1e-4, 1e-4)))
    with pytest.raises(ValueError, match="leave probabilities"):
        AutoIMM(P0.c_d, 14, config=IMMConfig(leave=(1.0, 1e-4, 1e-4)))
    with pytest.raises(ValueError, match="temper"):
        AutoIMM(P0.c_d, 14, config=IMMConfig(temper=0.0))
    with pytest.raises(ValueError, match="held_rule"):
        AutoIMM(P0.c_d, 14, config=IMMConfig(held_rule="sometimes"))


@pytest.mark.parametrize("e_mix", [-0.99999, -0.5, 0.0, 0.5, 0.99999])
@pytest.mark.parametrize("e_brake", [-0.99999, -0.5, 0.0, 0.5, 0.99999])
def test_the_rules_doubt_by_their_own_beliefs(e_mix, e_brake):
    """|E[sign θ̇]| below the bar is doubt: "brake" asks jkf_brake's belief, "mixture" the mixture's,
    "both" doubts only where both do."""
    from estimator.imm import _RULE_CODES, _doubts

    sure = 0.9999
    mix, brk = abs(e_mix) < sure, abs(e_brake) < sure
    expect = {"gated": brk, "brake": brk, "mixture": mix, "both": mix and brk}
    for rule, want in expect.items():
        assert bool(_doubts(e_mix, e_brake, _RULE_CODES[rule], sure)) is want, rule


# ------------------------------------------------------------------------------------------------
# mode probabilities, through ControlStep (the chosen configuration)


def _auto_run(case_name: str, bits: int = 14):
    from tools.tune.auto import run_case
    from tools.tune.cases import paper_cases

    case = {c.name: c for c in paper_cases(bits)}[f"{case_name} {bits}b"]
    return case, run_case(case, "auto")


@pytest.fixture(scope="module")
def s4_run():
    return _auto_run("S4")


def test_mode_probabilities_sum_to_one_and_stay_in_the_unit_interval(s4_run):
    for _, run in (s4_run, _auto_run("S1")):
        mu = run.mu
        assert mu.shape[1] == 3
        np.testing.assert_allclose(mu.sum(axis=1), 1.0, atol=1e-12)
        assert (mu >= 0.0).all() and (mu <= 1.0).all()
        assert mu.min() < 0.01 and mu.max() > 0.99  # the probabilities do move


@pytest.mark.parametrize("sid", ["S1", "S2"])
def test_in_pure_free_motion_the_brake_mode_stays_unlikely(sid):
    """No brake ever acts: jkf_brake's model is jkf_rate's with more process noise, so the data
    should rarely prefer it (stated: mean probability < 8 %, above one half in < 8 % of the samples;
    measured with AUTO_CONFIG at 14 bits: S2 5.1 % and 5.2 %, S1 0.23 % and 0. The tempered
    likelihood (γ = 0.5) tells two models that differ only by their process noise apart less
    sharply than γ = 1 did (the configuration before: 3.7 % above one half)."""
    _, run = _auto_run(sid)
    assert np.abs(run.u).max() == 0.0  # free motion indeed
    p = run.mu[:, 2]
    assert p.mean() < 0.08, p.mean()
    assert (p > 0.5).mean() < 0.08, (p > 0.5).mean()


def test_on_s4_the_brake_mode_dominates_while_the_brakes_act(s4_run):
    """S4 at 14 bits: while a brake is on (the plant receives a torque magnitude), jkf_brake's mode
    has a mean probability above one half and is the most probable in most samples (stated: ≥ 60 %;
    measured with AUTO_CONFIG: 0.63 and 65 %). jkf_brake releases the joints whose direction it
    doubts, so with it in charge of releases S4's joints are never stuck under a brake."""
    _, run = s4_run
    braked = (run.u > 0.0).any(axis=1)
    assert braked.sum() > 1000  # the controller does brake
    p = run.mu[braked]
    assert (p.argmax(axis=1) == 2).mean() >= 0.6, (p.argmax(axis=1) == 2).mean()
    assert p[:, 2].mean() > 0.5, p[:, 2].mean()


def test_control_step_reports_the_force_std_and_the_held_joints():
    _, run = _auto_run("S6c")  # the compensated brakes hold joints (14 % of the samples)
    assert run.F_std is not None and run.F_std.shape == run.F_hat.shape
    assert np.isfinite(run.F_std).all() and (run.F_std > 0.0).all()
    assert run.held is not None and run.held.any()
    # a held joint's torque is anywhere in ±u: the deviation is wider there
    held = run.held.any(axis=1)
    assert np.median(run.F_std[held].max(axis=1)) > np.median(run.F_std[~held].max(axis=1))
