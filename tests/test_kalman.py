"""The constant-velocity Kalman filter: filterpy equality, convergence, sine response, wrap-around."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise, Q_discrete_white_noise
from scipy.linalg import solve_discrete_are

from estimator.kalman import TUNED_Q, FilterpyVelocity, KalmanVelocity, lsb, process_noise, tuned_q
from estimator.sensing import decode_register
from firmware_sim.encoder_node import quantise

DT = 1e-3


def encoder(theta: float, bits: int, offset: float = 0.0) -> float:
    """What the host decodes: the encoder node's floor quantiser, then the half-count decode."""
    return decode_register(quantise(theta, bits, offset), bits)


def test_process_noise_is_filterpy_continuous_white_noise_not_discrete():
    q, T = 3.7, 1e-3
    Q11, Q12, Q22 = process_noise(q, T)
    ref = Q_continuous_white_noise(dim=2, dt=T, spectral_density=q)
    np.testing.assert_allclose([[Q11, Q12], [Q12, Q22]], ref, rtol=1e-12)
    # the other model with the same number is a different filter (the pitfall in the notes)
    assert not np.allclose(ref, Q_discrete_white_noise(dim=2, dt=T, var=q), rtol=0.1)


def _measurements(n: int, bits: int) -> list[tuple]:
    t = np.arange(n) * DT
    th = np.stack([0.3 * np.sin(2 * np.pi * 1.3 * t) + 0.5, 2.0 * t - 1.0,
                   0.2 * np.sin(2 * np.pi * 5.0 * t) * np.exp(-t)], axis=1)
    return [tuple(encoder(v, bits) for v in row) for row in th]


@pytest.mark.parametrize("bits,q", [(14, None), (12, 50.0), (16, 0.5)])
def test_equals_filterpy_states_and_covariances(bits, q):
    zs = _measurements(4000, bits)
    fast, ref = KalmanVelocity(DT, bits, q), FilterpyVelocity(DT, bits, q)
    sf, sr = fast.init(zs[0]), ref.init(zs[0])
    diff, scale = np.zeros(5), np.zeros(5)  # per component: max |ours − filterpy|, max |filterpy|
    for k, z in enumerate(zs[1:], 1):
        dt = 2 * DT if k % 997 == 0 else DT  # a missed frame now and then: variable dt
        sf, wf = fast.step(sf, z, dt)
        sr, wr = ref.step(sr, z, dt)
        for j in range(3):
            kf = sr[j]
            mine = np.array(sf[j])
            theirs = np.array([kf.x[0, 0], kf.x[1, 0], kf.P[0, 0], kf.P[0, 1], kf.P[1, 1]])
            assert kf.P[0, 1] == pytest.approx(kf.P[1, 0], rel=1e-12)
            diff = np.maximum(diff, np.abs(mine - theirs))
            scale = np.maximum(scale, np.abs(theirs))
            assert wf[j] == mine[1] and wr[j] == theirs[1]
    # relative to each component's range (a rate crossing zero has no useful pointwise relative error)
    assert (diff <= 1e-9 * scale).all(), diff / scale


def test_converges_on_constant_velocity_ramp():
    bits, w = 14, 1.7  # rad/s: 4.4 counts per sample
    kf = KalmanVelocity(DT, bits)
    st = kf.init((encoder(0.1, bits), encoder(-0.2, bits), encoder(0.3, bits)))
    est = []
    for k in range(1, 3000):
        t = k * DT
        st, v = kf.step(st, (encoder(0.1 + w * t, bits), encoder(-0.2 - w * t, bits),
                             encoder(0.3 + 0.0 * t, bits)), DT)
        est.append(v)
    est = np.array(est)
    tail = est[-1000:]
    assert abs(tail[:, 0].mean() - w) < 0.002 * w and abs(tail[:, 1].mean() + w) < 0.002 * w
    assert abs(tail[:, 2].mean()) < 1e-3
    assert np.abs(tail[:, 0] - w).max() < 0.1 * w  # noise of quantisation only, no drift
    # and the posterior rate variance settled to the steady-state Riccati solution (scipy)
    R = lsb(bits) ** 2 / 12
    F = np.array([[1.0, DT], [0.0, 1.0]])
    Q = Q_continuous_white_noise(2, DT, kf.q)
    Pp = solve_discrete_are(F.T, np.array([[1.0], [0.0]]), Q, np.array([[R]]))  # prior covariance
    K = Pp[:, 0] / (Pp[0, 0] + R)
    P_post = (np.eye(2) - np.outer(K, [1.0, 0.0])) @ Pp
    assert st[0][4] == pytest.approx(P_post[1, 1], rel=1e-6)


def test_sine_matches_the_steady_state_frequency_response():
    """Nearly unquantised (24-bit) sine: after the transient, the estimate is the analytic rate
    passed through the steady-state filter's transfer function (computed independently with the
    Riccati solution), and close to the true rate."""
    bits, q, A, f = 24, 50.0, 0.4, 2.0
    R = lsb(bits) ** 2 / 12
    kf = KalmanVelocity(DT, bits, q)
    n = 4000
    t = np.arange(n) * DT
    th = A * np.sin(2 * np.pi * f * t)
    st = kf.init((encoder(th[0], bits),) * 3)
    est = np.zeros(n)
    for k in range(1, n):
        z = encoder(th[k], bits)
        st, v = kf.step(st, (z, z, z), DT)
        est[k] = v[0]
    F = np.array([[1.0, DT], [0.0, 1.0]])
    H = np.array([[1.0, 0.0]])
    Pp = solve_discrete_are(F.T, H.T, Q_continuous_white_noise(2, DT, q), np.array([[R]]))
    K = (Pp @ H.T / (Pp[0, 0] + R)).ravel()
    # x_k = (I − K H) F x_{k−1} + K z_k  →  rate = [0 1] (zI − A)^-1 K z
    Acl = (np.eye(2) - np.outer(K, H)) @ F
    zf = np.exp(1j * 2 * np.pi * f * DT)
    Hv = (np.linalg.solve(zf * np.eye(2) - Acl, K) * zf)[1]
    expected = np.real(A * Hv * np.exp(1j * 2 * np.pi * f * t) / 1j)  # response to A sin(ωt)
    tail = slice(2000, n)
    np.testing.assert_allclose(est[tail], expected[tail], atol=2e-4 * A * 2 * np.pi * f)
    true_rate = A * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    rms = np.sqrt(np.mean((est[tail] - true_rate[tail]) ** 2))
    assert rms < 0.05 * A * 2 * np.pi * f


def test_sine_error_bound_at_14_bits():
    """Default filter, 14-bit encoder, a 1 Hz 0.3 rad sine (1.9 rad/s peak): RMS rate error
    below 4 % of the peak rate (measured ≈ 2 %: quantisation noise plus lag)."""
    bits, A, f = 14, 0.3, 1.0
    kf = KalmanVelocity(DT, bits)
    offs = (0.0, lsb(bits) / 3, 2 * lsb(bits) / 3)
    t = np.arange(3000) * DT
    th = A * np.sin(2 * np.pi * f * t) + 0.8
    st = kf.init(tuple(encoder(th[0], bits, o) for o in offs))
    err = []
    for k in range(1, len(t)):
        st, v = kf.step(st, tuple(encoder(th[k], bits, o) for o in offs), DT)
        if t[k] > 0.5:
            err.append(np.array(v) - A * 2 * np.pi * f * math.cos(2 * np.pi * f * t[k]))
    rms = np.sqrt(np.mean(np.array(err) ** 2))
    assert rms < 0.04 * A * 2 * np.pi * f, rms


def test_wrap_around_through_pi():
    """A joint spinning at 6 rad/s through ±π (the encoder reports mod one revolution, wrapped to
    [−π, π)): no rate spike at the wrap, and the same numbers as filterpy on the unwrapped angle."""
    bits, w = 14, 6.0
    fast, ref = KalmanVelocity(DT, bits), FilterpyVelocity(DT, bits)
    th0 = 3.0
    z0 = encoder(th0, bits)
    sf, sr = fast.init((z0,) * 3), ref.init((z0 + 0.0,) * 3)
    wraps = 0
    prev = z0
    for k in range(1, 4000):
        th = th0 + w * k * DT
        z = encoder(th, bits)
        assert -math.pi <= z < math.pi
        wraps += z < prev - math.pi
        prev = z
        sf, vf = fast.step(sf, (z, z, z), DT)
        # filterpy gets the unwrapped measurement: the true angle's own quantisation, no mod
        zu = th + (z - th + math.pi) % (2 * math.pi) - math.pi
        sr, vr = ref.step(sr, (zu, zu, zu), DT)
        assert vf[0] == pytest.approx(vr[0], rel=1e-9, abs=1e-9)
        if k > 500:
            assert abs(vf[0] - w) < 0.3
    assert wraps >= 3
    assert sf[0][0] > math.pi  # the filter's own angle is continuous (unwrapped)


def test_missing_frame_predicts_over_the_real_interval():
    kf = KalmanVelocity(DT, 16, 10.0)
    lsb16 = lsb(16)
    st = kf.init((0.0, 0.0, 0.0))
    w = 2.0
    for k in range(1, 2000):
        z = round(w * k * DT / lsb16) * lsb16
        st, v = kf.step(st, (z, z, z), DT)
    z = round(w * 2001 * DT / lsb16) * lsb16  # sample 2000 lost: the next comes 2 ms later
    st2, v2 = kf.step(st, (z, z, z), 2 * DT)
    assert abs(v2[0] - w) < 0.05  # a 1-ms predict would read the 2-sample step as a rate jump
    st3, v3 = kf.step(st, (z, z, z), DT)
    assert abs(v3[0] - w) > abs(v2[0] - w)


def test_tuned_q_table_and_interpolation():
    assert tuned_q(14) == TUNED_Q[14]
    q13 = tuned_q(13)
    assert min(TUNED_Q[12], TUNED_Q[14]) < q13 < max(TUNED_Q[12], TUNED_Q[14])
    assert math.log(q13) == pytest.approx(0.5 * (math.log(TUNED_Q[12]) + math.log(TUNED_Q[14])))
    assert KalmanVelocity(DT, 14).q == TUNED_Q[14]
    assert KalmanVelocity(DT, 14).r == pytest.approx((2 * math.pi / 16384) ** 2 / 12)


@pytest.mark.parametrize("kw,match", [
    ({"dt": 0.0}, "dt"), ({"bits": 0}, "resolution"), ({"bits": 14.0}, "resolution"),
    ({"q": -1.0}, "q and r"), ({"r": 0.0}, "q and r"), ({"p0_rate": -1.0}, "p0_rate"),
])
def test_bad_parameters(kw, match):
    with pytest.raises(ValueError, match=match):
        KalmanVelocity(**kw)


def test_bad_step_dt():
    kf = KalmanVelocity()
    st = kf.init((0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="dt must be > 0"):
        kf.step(st, (0.0, 0.0, 0.0), 0.0)


def test_state_is_immutable_tuples():
    kf = KalmanVelocity()
    st = kf.init((0.1, 0.2, 0.3))
    st2, _ = kf.step(st, (0.1001, 0.2, 0.3), DT)
    assert isinstance(st2, tuple) and all(isinstance(s, tuple) for s in st2)
    assert st == kf.init((0.1, 0.2, 0.3))  # stepping did not change the old state
