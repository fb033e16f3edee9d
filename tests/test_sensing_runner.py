"""The offline runner with encoder sensing: bus-identical angles, no true θ̇ on the host side,
reasonable S1/S2 errors at 14 bits, and near-ideal results with 24-bit encoders."""

from __future__ import annotations

import math

import numpy as np
import pytest

import firmware_sim.offline as runner
from estimator.control_step import ControlStep
from estimator.metrics import table3
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.encoder_node import EncoderNode

SCN = paper_scenarios()


def _metrics(res) -> tuple[float, float]:
    m = table3(res.t, res.F_true, res.F_hat)
    return m["mean_direction_error_deg"], m["mean_magnitude_error_pct"]


def test_host_sees_decoded_counts_and_no_true_rate(monkeypatch):
    seen = []

    class Spy(ControlStep):
        def step(self, state, meas, F_d=None):
            seen.append(meas)
            return super().step(state, meas, F_d)

    monkeypatch.setattr("estimator.assembly.ControlStep", Spy)  # the one assembly path builds it
    scn = SCN[1].with_(duration=0.2)
    sensing = Sensing("encoder_kalman", 14)
    res = runner.run_scenario(scn, "momentum", sensing=sensing)
    assert len(seen) == len(res.t)
    node = EncoderNode(bits=14, offsets=sensing.offsets_rad)  # the bus path's quantiser
    lsb = 2 * math.pi / 2**14
    for k, m in enumerate(seen):
        assert m.theta_dot is None
        counts = node.counts(tuple(res.theta[k]))
        for j in range(3):
            # the runner's angle is the node's register value, half-count centred
            assert m.theta[j] == pytest.approx((counts[j] + 0.5) * lsb, abs=1e-12)
            assert abs(m.theta[j] - res.theta[k, j] - sensing.offsets_rad[j]) <= lsb / 2 + 1e-12
    # the rate the host used is the filter's, not the truth
    assert not np.array_equal(res.theta_dot_hat, res.theta_dot)
    assert np.sqrt(np.mean((res.theta_dot_hat - res.theta_dot) ** 2)) < 0.1


def test_default_sensing_is_ideal_and_unchanged():
    scn = SCN[2].with_(duration=0.3)
    a = runner.run_scenario(scn, "ndo_best")
    b = runner.run_scenario(scn, "ndo_best", sensing=Sensing())
    assert a.sensing.ideal
    np.testing.assert_array_equal(a.F_hat, b.F_hat)
    np.testing.assert_array_equal(a.theta_dot_hat, a.theta_dot)


@pytest.mark.parametrize("sid,est,dir_max,mag_max", [
    # measured at 14 bits (default q; the encoder gain rule: momentum 200 1/s, ndo_best 0.02): S1 ndo
    # 3.95° 5.8 %, momentum 9.6° 4.8 %; S2 ndo_best 13.4° 11.3 %, momentum 9.3° 16.5 %. Bounds ≈ 1.5×.
    (1, "ndo", 6.0, 9.0), (1, "momentum", 15.0, 7.5),
    (2, "ndo_best", 20.0, 17.0), (2, "momentum", 14.0, 25.0),
])
def test_encoder_kalman_errors_are_finite_and_reasonable(sid, est, dir_max, mag_max):
    res = runner.run_scenario(SCN[sid], est, sensing=Sensing("encoder_kalman", 14))
    assert np.isfinite(res.F_hat).all()
    d, m = _metrics(res)
    ideal = _metrics(runner.run_scenario(SCN[sid], est))
    assert d < dir_max and m < mag_max
    assert d > ideal[0]  # quantised angles and a filtered rate cost accuracy


@pytest.mark.parametrize("sid", [1, 2])
def test_24_bit_encoders_approach_ideal_sensing(sid):
    """Measured |Δ| to ideal (S1/S2, all three estimators): ≤ 0.37° direction, ≤ 0.67 pp magnitude,
    the remaining sample-delay of a causal rate estimate. Tolerance 0.6° / 1.0 pp; a 14-bit
    encoder is far outside it (momentum S1: +43°)."""
    for est in ("ndo", "ndo_best", "momentum"):
        ideal = _metrics(runner.run_scenario(SCN[sid], est))
        fine = _metrics(runner.run_scenario(SCN[sid], est, sensing=Sensing("encoder_kalman", 24)))
        assert abs(fine[0] - ideal[0]) < 0.6, (est, fine, ideal)
        assert abs(fine[1] - ideal[1]) < 1.0, (est, fine, ideal)
