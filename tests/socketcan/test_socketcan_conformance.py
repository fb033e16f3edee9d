"""On a real SocketCAN channel (vcan0, the CI guest): the conformance kit passes our emulator, every
rule, and names the rule an 8 ms watchdog breaks. The kit and the emulator are two sockets on the
channel, the emulator in lockstep driven by the kit (exact, however slow the guest is); node base
0x200, so a developer's device at the default base on vcan0 does not interfere. This is
`pytest --hil-interface socketcan --hil-conformance`'s session (tools/conformance/plugin.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tools.conformance.plugin import results_for
from tools.conformance.rules import IDS

pytestmark = pytest.mark.socketcan
FAULTS = Path(__file__).resolve().parents[2] / "examples" / "firmware_faults"


def test_the_emulator_passes_every_rule_on_vcan0(hil_options) -> None:
    res = results_for(hil_options, node_base=0x200)
    assert list(res) == list(IDS)
    bad = [r.line() for r in res.values() if r.status != "pass"]
    assert not bad, bad


def test_an_8_ms_watchdog_fails_watchdog_timing_on_vcan0(hil_options) -> None:
    from driver.bus.transport import open_bus
    from tools.conformance.runner import check

    def sock():
        return open_bus(None, interface="socketcan", channel=hil_options.socketcan_channel)

    results, _ = check(sock, "emulate", node_base=0x200, faults=FAULTS / "watchdog_8ms.toml",
                       only=("watchdog.timing", "heartbeat.rate"), timeout=hil_options.timeout)
    res = {r.rule: r for r in results}  # the one it breaks, and one it keeps
    assert res["heartbeat.rate"].status == "pass", res["heartbeat.rate"].line()
    assert res["watchdog.timing"].status == "fail" and "went to zero 8 ms" in res["watchdog.timing"].message
