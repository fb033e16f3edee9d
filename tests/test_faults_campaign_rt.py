"""The fault campaign (issue 6) in real time: the device emulator in another process on the hub
(tools/bench/faults/harness.py's probed Device), the daemon here or as ``haptics daemon``. Counts are
checked exactly against the device's and the daemon's own logs; times only loosely (this machine
is shared and noisy: ``haptics bench faults`` reports the numbers)."""

from __future__ import annotations

import pytest

from tools.bench.faults.dup_delay import run_dup_delay
from tools.bench.faults.harness import Spike
from tools.bench.faults.kill import run_kill
from tools.bench.faults.reboot import run_reboot


def test_duplicates_and_delay_spikes_are_counted_and_no_command_is_applied_twice() -> None:
    spikes = (Spike("tx", 0.5, 0.004, 0.006), Spike("rx", 0.8, 0.004, 0.006),
              Spike("tx", 1.1, 0.030, 0.040), Spike("rx", 1.5, 0.030, 0.040))
    r = run_dup_delay(duration=2.0, duplicate=0.03, seed=3, spikes=spikes)
    assert not r["crashed"]
    inj = r["injected"]
    assert inj["tx"]["duplicated"] > 10 and inj["rx"]["duplicated"] > 10
    # both spikes held frames (how many depends on how fast this machine ran the device then)
    assert inj["spiked"]["tx"] >= 1 and inj["spiked"]["rx"] >= 1
    # the host: its stale count is the one the device's send log gives (sequence numbers)
    assert r["host_stale_frames"] == r["host_stale_expected"] >= r["host_duplicate_encoder_frames"] > 0
    # the node: every frame it got was one the daemon sent; duplicates and late ones rejected
    assert r["node_unknown_frames"] == 0
    assert r["node_rejected_stale"] == r["node_stale_expected"] >= r["node_duplicate_copies"] > 0
    assert r["duplicate_copies_accepted"] == 0 and r["commands_applied_twice"] == 0
    assert r["stale_events"] >= 1  # the 30 ms hold of the device's frames is past the 10 ms stale limit


def test_sigkill_of_the_daemon_the_watchdog_zeroes_the_currents() -> None:
    r = run_kill(repeats=1)
    assert not r["device_crashed"]
    (k,) = r["runs"]
    assert k["daemon_returncode"] == -9 and k["valid"], k  # killed while the coils were driven
    assert k["current_at_kill_A"] > 0.005
    # exact by design: the watchdog expires at the 5th sample after the last command the node applied
    assert k["watchdog_tripped"] and k["samples_last_command_to_watchdog"] == 5 and k["fault_heartbeat_state"]
    # zero for good (by the watchdog or by a zero command still in flight), loosely timed: ~5 ms
    # + in-flight frames + this machine's stalls
    assert 0 < k["kill_to_zero_ms"] <= k["kill_to_watchdog_ms"] < 50.0


@pytest.mark.parametrize("node, boot", [("both", 10), ("encoder", 0)])
def test_a_node_reboot_is_noticed_and_control_resumes_quickly(node, boot) -> None:
    r = run_reboot(at=0.6, node=node, duration=1.2)
    assert not r["crashed"]
    assert r["reboots_noticed"] == (2 if node == "both" else 1)  # the BOOT heartbeats
    assert r["telemetry_resync_rows"] >= 2  # the first sample and the restart
    # the brake node ignores commands for its 10 boot samples, then takes the first answer to a
    # sample sent after the reboot
    assert boot <= r["reboot_resync_samples"] <= boot + 20
    # how many answers land in the 10 boot samples depends on this machine's speed then: some do
    assert r["commands_ignored_while_booting"] >= (1 if boot else 0)
    assert r["reboot_resync_ms"] < 100.0
