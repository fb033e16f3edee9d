"""S1–S6 through the bus: the daemon + the emulator in lockstep (``--hil-interface``, default the
in-process virtual bus) give the offline report's Table 3 numbers.

Both sides sense the same way: 14-bit encoders with the staggered mounting offsets
(``Sensing(...).offsets_rad`` goes to the emulator), the host's half-count decode and the Kalman
velocity filter. Estimator: the scenario's ``momentum`` row (gain 5000 1/s) for all six. Full
scenario durations (3 s for S1/S2, 4 s for S3–S6), so the numbers are the report's own runs.

Two references:

* ``run_scenario(scn, "momentum", sensing=SENSING)`` — exactly what ``haptics report --sensing
  encoder_kalman`` prints. S1, S2 (free motion: no command matters) and S5, S6 agree within 1 %.
  S3 and S4 do not, and cannot: the bus does two things the offline runner does not model — the
  brake node ignores the commands of its 10 boot samples, and BRAKE_CMD carries currents in
  0.1 mA steps (S3 renders 0.1 N with ~5 mA, so one step is 2 %) — and the controlled, stick–slip
  runs amplify such differences. Measured: S3 −2.2 % on the mean direction error (the current
  steps alone), S4 +1.2 % on the mean magnitude error; the max direction error, one sample, moves
  by −38 % (S3, edges excluded) and +7.8 % (S4, the boot phase alone). So for S3/S4 the means are
  held to 3 % and the max is not compared with the plain run.
* the same offline run with those two bus effects modelled (:class:`WireBrake`): then the bus run
  equals it sample by sample (F̂ within 1e-6 N, the Kalman rates within 1e-6 rad/s) for all six —
  the bus, the codec and the daemon add nothing else — and Table 3 agrees within 1 % (far less).
"""

from __future__ import annotations

import numpy as np
import pytest

import tools.runner
from driver.protocol import CURRENT_LSB
from estimator.metrics import table3
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.brake import brake_for_scenario
from tools.hil.device import BOOT_SAMPLES
from tools.runner import run_scenario

SENSING = Sensing("encoder_kalman", encoder_bits=14)
ESTIMATOR = "momentum"
KEYS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")
#: against the plain offline report: (relative tolerance of the means, compare the max?) per scenario
PLAIN = {1: (0.01, True), 2: (0.01, True), 3: (0.03, False), 4: (0.03, False), 5: (0.01, True),
         6: (0.01, True)}
ZERO3 = (0.0, 0.0, 0.0)


class WireBrake:
    """The brake as the host's commands reach it over the bus: nothing during the brake node's
    boot (its first ``boot`` samples), then the currents on the wire's 0.1 mA grid."""

    def __init__(self, brake, boot: int = BOOT_SAMPLES) -> None:
        self.brake, self.boot, self.n = brake, boot, 0

    def reset(self) -> None:
        self.brake.reset()
        self.n = 0

    def step(self, currents, dt: float):
        if self.n < self.boot:
            currents = ZERO3
        else:
            currents = tuple(round(c / CURRENT_LSB) * CURRENT_LSB for c in currents)
        self.n += 1
        return self.brake.step(currents, dt)


def offline_over_the_wire(monkeypatch: pytest.MonkeyPatch, scn):
    """The offline runner with the bus's two effects on the brake commands (see WireBrake)."""
    with monkeypatch.context() as m:
        m.setattr(tools.runner, "brake_for_scenario", lambda hyst, params: WireBrake(brake_for_scenario(
            hyst, params)))
        return run_scenario(scn, ESTIMATOR, sensing=SENSING)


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
def test_table3_through_the_bus_equals_the_offline_report(sid: int, hil_daemon, monkeypatch) -> None:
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

    wired = offline_over_the_wire(monkeypatch, scn)
    np.testing.assert_allclose(bus.F_hat, wired.F_hat, rtol=0, atol=1e-6)
    np.testing.assert_allclose(bus.telemetry["theta_dot"], wired.theta_dot_hat, rtol=0, atol=1e-6)
    # TRUTH frames carry 1 mN; the in-process emulator's own record is exact
    np.testing.assert_allclose(bus.F_true, wired.F_true, rtol=0, atol=1e-9 if bus.truth is not None else 6e-4)
    assert_table3_close(ours, metrics(wired.t, wired.F_true, wired.F_hat, scn), 0.01, "bus vs offline+wire")

    plain = run_scenario(scn, ESTIMATOR, sensing=SENSING)
    rel, with_max = PLAIN[sid]
    keys = KEYS if with_max else tuple(k for k in KEYS if not k.startswith("max"))
    assert_table3_close(ours, metrics(plain.t, plain.F_true, plain.F_hat, scn), rel, "bus vs offline report",
                        keys)
