"""The q rule reproduces the tabulated 14-bit value, and the benchmark measures both filters."""

from __future__ import annotations

import json
import statistics

import pytest

from estimator.kalman import TUNED_Q
from estimator.sensing import Sensing
from tools.bench.kalman import rate_errors, true_trajectories
from tools.cli import main


@pytest.fixture(scope="module")
def traj():
    return true_trajectories()


def test_tabulated_14_bit_q_is_the_rules_minimum(traj):
    """The rule's cost (mean relative rate error over the six paper motions) is lower at
    TUNED_Q[14] than at half or twice it, and the value it reaches is the documented 5.1 %."""
    def cost(q: float) -> float:
        return statistics.fmean(rate_errors(traj, Sensing("encoder_kalman", 14, q)).values())

    q = TUNED_Q[14]
    c = cost(q)
    assert c < cost(q / 2) and c < cost(2 * q)
    assert c == pytest.approx(0.051, abs=0.002)
    # and the pooled-absolute alternative (q ≈ 30) is worse for the slow motions (S1, S3, S5)
    slow_tuned = rate_errors(traj, Sensing("encoder_kalman", 14, q))
    slow_30 = rate_errors(traj, Sensing("encoder_kalman", 14, 30.0))
    assert all(slow_30[s] > 1.5 * slow_tuned[s] for s in (1, 3, 5))


def test_bench_kalman_writes_costs(tmp_path):
    out = tmp_path / "k.json"
    assert main(["bench", "kalman", "--steps", "400", "--json", str(out)]) == 0
    c = json.loads(out.read_text())["cost_us"]["14"]
    for k in ("kalman_velocity", "filterpy", "control_step_ideal_sensing", "control_step_kalman_velocity",
              "control_step_filterpy"):
        assert c[k]["p50"] > 0 and c[k]["p99"] >= c[k]["p50"]
    assert c["filterpy"]["p50"] > 3 * c["kalman_velocity"]["p50"]  # loose: measured ≈ 30×
