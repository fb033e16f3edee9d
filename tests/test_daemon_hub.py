"""Daemon (this process) + emulator (`haptics sim --lockstep`, another process) over the hub.

The harness is the HIL plugin's hub transport (tools/hil: a private hub on 127.0.0.1, the daemon
joins it first, then `haptics sim` starts), whatever ``--hil-interface`` says."""

from __future__ import annotations

import re

import numpy as np

from tools.hil.daemon_run import run_daemon
from tools.hil.device import HilOptions


def test_lockstep_over_the_hub_with_the_emulator_in_another_process() -> None:
    n = 1500
    # a `haptics sim` that exits with an error makes run_daemon raise (after closing everything)
    run = run_daemon(HilOptions(interface="hub", timeout=20.0), 3, n_cycles=n)
    assert run.truth is None  # nothing of the device in this process
    out = run.device_stats["haptics_sim"]
    s, tel = run.summary, run.telemetry
    # lockstep: not a frame lost or repeated, whatever the two processes' scheduling did
    assert s["cycles"] == n and s["missed_frames"] == 0 and s["stale_frames"] == 0 and s["stale_events"] == 0
    np.testing.assert_array_equal(tel["k"], np.arange(n))
    np.testing.assert_array_equal(tel["counter"], np.arange(n) % 256)
    assert not np.isnan(tel["F_true"]).any()  # every sample's TRUTH frame found its row
    # S3's operator: a ±0.4 N square wave on z only (no hand impedance)
    np.testing.assert_allclose(np.abs(tel["F_true"][:, 2]), 0.4, atol=1e-3)
    np.testing.assert_allclose(tel["F_true"][:, :2], 0.0, atol=1e-3)
    # the device's own account: every command after its boot accepted, the last ones zero
    m = re.search(r"cmd ok=(\d+) rejected=(\d+) ignored=(\d+)", out)
    assert m, out
    ok, rejected, ignored = map(int, m.groups())
    assert rejected == 0 and ignored == 10 and ok == n - 10 + run.daemon.client.zero_repeats
