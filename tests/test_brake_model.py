"""Simulated particle brake: Fig. 3(b) loop shape, coil lag vs the analytic step response, scaling."""

import math
from dataclasses import replace

import numpy as np
import pytest

from estimator import preisach as pr
from estimator.params import PAPER
from firmware_sim.brake import BrakeConfig, ParticleBrake, brake_density

DT = 1e-3
IMAX, TMAX = PAPER.brake_max_current, PAPER.brake_max_torque


def ramp(a, b, k):
    return np.linspace(a, b, k + 1)[1:]


@pytest.fixture(scope="module")
def major_loop():
    """Quasi-static major loop (no coil lag): currents and torques on both branches."""
    brake = ParticleBrake(PAPER, config=BrakeConfig(coil_tau=0.0))
    up = ramp(0.0, IMAX, 2000)
    down = ramp(IMAX, 0.0, 2000)
    t_up = brake.run(up, DT)[:, 0]
    t_down = brake.run(down, DT)[:, 0]
    return up, t_up, down[::-1], t_down[::-1]


def test_rising_branch_below_falling(major_loop):
    i_up, t_up, i_dn, t_dn = major_loop
    grid = np.linspace(0.05, 0.95, 19) * IMAX
    rise, fall = np.interp(grid, i_up, t_up), np.interp(grid, i_dn, t_dn)
    assert np.all(rise < fall)
    assert np.max(fall - rise) > 0.1 * TMAX  # a real loop, not numerical noise
    # the rising branch lags below the linear command everywhere inside the range
    assert np.all(rise < TMAX * grid / IMAX)


def test_relative_error_largest_at_low_torque(major_loop):
    i_up, t_up, _, _ = major_loop
    cmd = TMAX * i_up / IMAX
    rel = np.abs(t_up - cmd) / cmd
    band = lambda lo, hi: rel[(cmd > lo * TMAX) & (cmd <= hi * TMAX)].mean()  # noqa: E731
    low, mid, high = band(0.05, 0.25), band(0.4, 0.6), band(0.75, 0.95)
    assert low > mid > high
    assert low > 2.0 * high


def test_full_and_zero_current():
    brake = ParticleBrake(PAPER)
    for _ in range(500):  # 25 coil time constants
        T = brake.step((IMAX, 2 * IMAX, IMAX), DT)
    assert T == pytest.approx((TMAX,) * 3, abs=1e-9)  # saturates at brake_max_torque
    for _ in range(500):
        T = brake.step((0.0, -1.0, 0.0), DT)  # negative setpoints clip to 0
    assert T == pytest.approx((brake.config.drag_torque,) * 3, abs=1e-9)
    assert brake.config.drag_torque > 0.0


def test_coil_lag_step_response():
    tau = 0.02
    for hyst in (True, False):
        brake = ParticleBrake(PAPER, hysteresis=hyst, config=BrakeConfig(coil_tau=tau))
        i0 = 0.4
        t, cur, torque = 0.0, [], []
        dts = [DT] * 40 + [0.5e-3] * 40 + [2e-3] * 20  # variable steps: exact discretisation
        times = []
        for dt in dts:
            torque.append(brake.step((i0, i0, i0), dt))
            t += dt
            times.append(t)
            cur.append(brake.coil_current)
        times, cur = np.array(times), np.array(cur)
        analytic = i0 * (1.0 - np.exp(-times / tau))
        np.testing.assert_allclose(cur[:, 1], analytic, rtol=0, atol=1e-12)
        # the 63 % point lies at t = τ
        k = int(np.argmin(np.abs(times - tau)))
        assert times[k] == pytest.approx(tau, abs=1e-12)
        assert cur[k, 0] == pytest.approx((1.0 - math.exp(-1.0)) * i0, abs=1e-9)
        if not hyst:
            d = brake.config.drag_torque
            np.testing.assert_allclose(np.array(torque)[:, 2], d + (TMAX - d) * analytic / IMAX, atol=1e-12)


def test_ideal_brake_is_the_linear_map():
    brake = ParticleBrake.ideal(PAPER)
    rng = np.random.default_rng(3)
    for c in rng.uniform(-0.1, 1.2 * IMAX, size=(50, 3)):
        T = brake.step(tuple(c), DT)
        np.testing.assert_allclose(T, TMAX * np.clip(c, 0.0, IMAX) / IMAX, atol=1e-12)


def test_torque_is_the_relay_grid_output():
    # the brake's torque = drag + span · (relay-matrix Preisach of its own coil current)
    cfg = BrakeConfig(n=20, coil_tau=0.015)
    brake = ParticleBrake(PAPER, config=cfg)
    mu = brake_density(cfg)
    assert mu.sum() == pytest.approx(1.0) and np.all(mu >= 0) and not np.triu(mu, 1).any()
    S = np.zeros((20, 20), dtype=np.uint8)
    rng = np.random.default_rng(4)
    cmd = np.repeat(rng.uniform(0, IMAX, 40), 15)
    for c in cmd:
        T = brake.step((c, 0.0, c), DT)
        S = pr.relay_update(S, brake.coil_current[0] / IMAX)
        y = pr.relay_output(S, mu)
        d = cfg.drag_torque
        assert T[0] == pytest.approx(d + (TMAX - d) * y, abs=1e-12)
        assert T[0] == T[2]


def test_torque_bounds_and_reset():
    brake = ParticleBrake(PAPER)
    rng = np.random.default_rng(5)
    T = brake.run(rng.uniform(-0.2, 1.5 * IMAX, (2000, 3)), DT)
    assert np.all(T >= 0.0) and np.all(T <= TMAX + 1e-12)
    brake.reset()
    assert brake.coil_current == (0.0, 0.0, 0.0)
    assert brake.step((0.0, 0.0, 0.0), DT) == pytest.approx((brake.config.drag_torque,) * 3)


def test_bad_input():
    brake = ParticleBrake(PAPER)
    with pytest.raises(ValueError, match="dt"):
        brake.step((0.1, 0.1, 0.1), 0.0)
    with pytest.raises(ValueError, match="NaN"):
        brake.step((0.1, float("nan"), 0.1), DT)
    with pytest.raises(ValueError):
        ParticleBrake(PAPER, config=BrakeConfig(coil_tau=-1.0))
    with pytest.raises(ValueError):
        ParticleBrake(replace(PAPER, brake_max_current=0.0))
    with pytest.raises(ValueError):
        ParticleBrake(PAPER, config=BrakeConfig(drag_torque=TMAX))
