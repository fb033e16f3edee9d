"""The conformance kit (tools/conformance): our emulator passes every rule, in this process and as
`haptics sim --lockstep` through the hub; an emulator with one firmware fault fails, naming exactly
the rule it breaks; the kit's own CRC agrees with the codec's; the CLI and the pytest plugin."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import can
import pytest

from driver.bus.hub import Hub
from driver.bus.transport import open_bus
from driver.protocol import crc8_j1850
from tools.cli import main
from tools.conformance import spec
from tools.conformance.rules import IDS
from tools.conformance.runner import check

ROOT = Path(__file__).resolve().parents[1]
FAULTS = ROOT / "examples" / "firmware_faults"
#: each fault file and the rules it must fail (all the others must pass)
BROKEN = {
    "watchdog_8ms.toml": {"watchdog.timing"},
    "heartbeat_20hz.toml": {"heartbeat.rate"},
    "accepts_stale.toml": {"reject.stale_counter", "reject.duplicate_counter", "conflict.report"},
    "ignores_crc.toml": {"reject.bad_crc"},
}
_n = iter(range(10**6))


def _virtual():
    chan = f"conf-{os.getpid()}-{next(_n)}"
    return lambda: can.Bus(interface="virtual", channel=chan)


def _outcome(results) -> tuple[set, set]:
    return {r.rule for r in results if r.status == "fail"}, {r.rule for r in results if r.status == "skip"}


def test_our_emulator_passes_every_rule() -> None:
    results, _ = check(_virtual(), "emulate")
    assert [r.rule for r in results] == list(IDS)
    assert _outcome(results) == (set(), set()), [r.line() for r in results if r.status != "pass"]


@pytest.mark.parametrize("fault", sorted(BROKEN))
def test_one_firmware_fault_fails_the_rule_it_breaks_and_only_that(fault: str) -> None:
    results, _ = check(_virtual(), "emulate", faults=FAULTS / fault)
    failed, skipped = _outcome(results)
    assert failed == BROKEN[fault] and not skipped, [r.line() for r in results if r.status != "pass"]
    for r in results:
        if r.status == "fail":
            assert r.message and "\n" not in r.message


def test_over_the_hub_with_haptics_sim_in_another_process() -> None:
    hub = Hub(port=0).start()
    try:
        args = ["--interface", "socketcand", "--port", str(hub.port), "--channel", hub.channel]

        def bus():
            return open_bus(None, interface="socketcand", port=hub.port, channel=hub.channel)

        ok, out = check(bus, "emulate-process", bus_args=args)
        assert _outcome(ok) == (set(), set()), [r.line() for r in ok if r.status != "pass"] + [out]
        bad, _ = check(bus, "emulate-process", bus_args=args, faults=FAULTS / "watchdog_8ms.toml")
        assert _outcome(bad)[0] == {"watchdog.timing"}
    finally:
        hub.stop()


def test_the_watchdog_rule_measures_the_period_exactly() -> None:
    """4 ms and 6 ms watchdogs fail too: the kit measures the trip against the device's own
    announcement latency (from the recovery), not with a sample of slack."""
    from firmware_sim.faults import FaultConfig, FirmwareFaults

    for w in (4, 6):
        res, _ = check(_virtual(), "emulate", faults=FaultConfig(firmware=FirmwareFaults(watchdog_samples=w)),
                       only=("watchdog.timing",))
        (r,) = res
        assert r.status == "fail" and f"went to zero {w} ms" in r.message, r.line()


def test_the_kit_s_crc_is_independent_and_agrees_with_the_codec() -> None:
    assert spec.crc8_j1850(b"123456789") == 0x4B  # the J1850 check value
    rng = random.Random(5)
    for _ in range(2000):
        data = rng.randbytes(rng.randint(0, 8))
        assert spec.crc8_j1850(data) == crc8_j1850(data)


def test_the_cli_exit_codes_and_json(tmp_path, capsys) -> None:
    js = tmp_path / "c.json"
    assert main(["conformance", "--interface", "virtual", "--channel", "cli-conf", "--emulate",
                 "--rules", "heartbeat.rate,reject.bad_crc", "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert [r["rule"] for r in doc["results"]] == ["heartbeat.rate", "reject.bad_crc"]
    assert main(["conformance", "--interface", "virtual", "--channel", "cli-conf2", "--emulate",
                 "--rules", "heartbeat.rate", "--faults", str(FAULTS / "heartbeat_20hz.toml")]) == 1
    assert "FAIL  heartbeat.rate" in capsys.readouterr().out
    assert main(["conformance", "--interface", "virtual", "--channel", "x", "--rules", "nope"]) == 2
    assert main(["conformance", "--interface", "virtual", "--channel", "x", "--faults",
                 str(FAULTS / "heartbeat_20hz.toml")]) == 2  # --faults only for our emulator


def test_the_pytest_plugin_adds_one_item_per_rule(tmp_path) -> None:
    (tmp_path / "test_nothing.py").write_text("def test_x():\n    pass\n")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--hil-conformance", str(tmp_path)]
    ok = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert ok.returncode == 0 and f"{len(IDS) + 1} passed" in ok.stdout, ok.stdout[-2000:]
    bad = subprocess.run(cmd + ["--hil-conformance-faults", str(FAULTS / "accepts_stale.toml")],
                         capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert bad.returncode == 1 and "3 failed" in bad.stdout
    assert "test_conformance[reject.stale_counter]" in bad.stdout


def test_the_protocol_doc_names_every_rule() -> None:
    doc = (ROOT / "docs" / "protocol.md").read_text()
    missing = [r for r in IDS if f"`{r}`" not in doc]
    assert not missing, f"docs/protocol.md does not name the rules {missing}"
