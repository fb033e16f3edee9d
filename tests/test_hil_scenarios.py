"""S1–S6 through the bus: the daemon + the emulator in lockstep (``--hil-interface``, default the
in-process virtual bus) give the offline report's Table 3 numbers.

Both sides sense the same way: 14-bit encoders with the staggered mounting offsets
(``Sensing(...).offsets_rad`` goes to the emulator), the host's half-count decode and the Kalman
velocity filter. Estimator: the scenario's ``momentum`` row (gain 5000 1/s) for all six. Full
scenario durations (3 s for S1/S2, 4 s for S3–S6), so the numbers are the report's own runs.

The offline runner models what the brake node does to the commands (``CommandedBrake``: nothing
applied during the node's 10 boot samples, currents on the wire's 0.1 mA grid), so the bus run
must equal ``run_scenario(scn, "momentum", sensing=SENSING)`` — what ``haptics report --sensing
encoder_kalman`` prints — sample by sample (F̂ within 1e-6 N, the Kalman rates within 1e-6 rad/s),
and Table 3 within the issue's 1 % (in fact far less): the bus, the codec and the daemon add no error.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator.mat3 import ZERO3
from estimator.metrics import table3
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.offline import run_scenario

SENSING = Sensing("encoder_kalman", encoder_bits=14)
ESTIMATOR = "momentum"
KEYS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")


def metrics(t, F_true, F_hat, scn) -> dict[str, dict]:
    edges = scn.force.edges(scn.duration)
    return {"all": table3(t, F_true, F_hat),
            "edges_excluded": table3(t, F_true, F_hat, edges, scn.edge_window)}


def assert_table3_close(ours: dict, ref: dict, rel: float, what: str, keys=KEYS) -> None:
    for sel in ("all", "edges_excluded"):
        assert ours[sel]["samples"] == ref[sel]["samples"], (what, sel)
        for k in keys:
            got, want = ours[sel][k], ref[sel][k]
            assert got == pytest.approx(want, rel=rel), (what, sel, k, got, want)


@pytest.mark.parametrize("sid", [1, 2, 3, 4, 5, 6])
def test_table3_through_the_bus_equals_the_offline_report(sid: int, hil_daemon) -> None:
    scn = paper_scenarios()[sid]
    n = int(round(scn.duration / scn.dt))
    bus = hil_daemon(sid, observer=ESTIMATOR, sensing=SENSING)
    s = bus.summary
    # lockstep: every sample, in order, none lost, none late; the brakes left at zero
    assert s["cycles"] == n and s["missed_frames"] == 0 and s["stale_events"] == 0 and s["step_errors"] == 0
    np.testing.assert_array_equal(bus.telemetry["k"], np.arange(n))
    if bus.final_setpoint is not None:
        assert bus.final_setpoint == ZERO3
    if bus.truth is not None:
        np.testing.assert_allclose(bus.truth["t"][:n], bus.t, atol=1e-12)  # the same samples
    ours = metrics(bus.t, bus.F_true, bus.F_hat, scn)

    off = run_scenario(scn, ESTIMATOR, sensing=SENSING)
    np.testing.assert_allclose(bus.F_hat, off.F_hat, rtol=0, atol=1e-6)
    np.testing.assert_allclose(bus.telemetry["theta_dot"], off.theta_dot_hat, rtol=0, atol=1e-6)
    # TRUTH frames carry 1 mN; the in-process emulator's own record is exact
    np.testing.assert_allclose(bus.F_true, off.F_true, rtol=0, atol=1e-9 if bus.truth is not None else 6e-4)
    assert_table3_close(ours, metrics(off.t, off.F_true, off.F_hat, scn), 0.01, "bus vs offline report")


@pytest.mark.parametrize("estimator", ["jkf_rate", "jkf_brake", "auto"])
def test_joint_state_estimators_through_the_bus_equal_the_offline_runner(estimator: str, hil_daemon) -> None:
    """S4 (the controller holds, releases and reverses joints) with the model-based estimators: the
    daemon builds them without a velocity filter and gives the offline runner's estimate sample by
    sample."""
    scn = paper_scenarios()[4]
    n = 1500
    bus = hil_daemon(4, observer=estimator, sensing=SENSING, n_cycles=n)
    assert bus.summary["cycles"] == n and bus.summary["step_errors"] == 0
    assert bus.daemon is not None and bus.daemon.step.velocity is None
    off = run_scenario(scn, estimator, sensing=SENSING)
    np.testing.assert_allclose(bus.F_hat, off.F_hat[:n], rtol=0, atol=1e-6)
    np.testing.assert_allclose(bus.telemetry["theta_dot"], off.theta_dot_hat[:n], rtol=0, atol=1e-6)


@pytest.mark.parametrize("sid,n", [(4, 1500), (7, 2500)])
def test_auto_through_the_bus_equals_the_offline_runner(sid: int, n: int, hil_daemon) -> None:
    """The default estimator, ``auto``, in lockstep: F̂, its rates, its F_hat_std and its held joints
    equal the offline runner's sample by sample (S4: the controller holds and releases joints; S7:
    free motion, then the wall's scene from 1.5 s)."""
    scn = paper_scenarios()[sid]
    bus = hil_daemon(sid, sensing=SENSING, n_cycles=n)  # the fixture's default observer: auto
    assert bus.observer == "auto"
    assert bus.summary["cycles"] == n and bus.summary["step_errors"] == 0
    off = run_scenario(scn, "auto", sensing=SENSING)
    np.testing.assert_allclose(bus.F_hat, off.F_hat[:n], rtol=0, atol=1e-6)
    np.testing.assert_allclose(bus.telemetry["theta_dot"], off.theta_dot_hat[:n], rtol=0, atol=1e-6)
    np.testing.assert_allclose(bus.telemetry["F_hat_std"], off.F_hat_std[:n], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(bus.telemetry["held"].astype(bool), off.held[:n])
    # not vacuous: the deviation moves (it widens with the brakes' torque; jkf_brake's releases
    # leave no joint held in these runs)
    assert np.ptp(off.F_hat_std[:n], axis=0).min() > 0
