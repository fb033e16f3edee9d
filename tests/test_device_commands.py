"""``--device FILE.toml`` on the commands: the daemon's model, node base, resolution and encoder
offsets come from the file; the emulator's truth too; a bad file is one line and exit 2."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from driver.client import DeviceClient
from driver.config import ConfigError, parse_config
from driver.protocol import RAD_PER_COUNT, EncoderSample, NodeIds, encode_encoder
from estimator.device_file import load_device
from tools.cli import main
from tools.hil.daemon_run import run_daemon
from tools.hil.device import HilOptions

ROOT = Path(__file__).resolve().parents[1]
DEVICE = """[inertia]
m_c = 0.02
[damping]
c_d = 0.02
[encoder]
bits = 12
offsets_deg = [3.0, -2.0, 1.5]
[bus]
node_base = 0x230
"""


@pytest.fixture
def device_file(tmp_path) -> Path:
    p = tmp_path / "dev.toml"
    p.write_text(DEVICE)
    return p


def test_the_daemon_config_takes_the_device_file(device_file) -> None:
    cfg = parse_config({}, "<t>", str(device_file))
    assert cfg.node_base == 0x230 and cfg.encoder_bits == 12
    p = cfg.params()
    assert p.c_d == 0.02 and p.m == pytest.approx(3 * 0.016 + 0.02) and p.gravity == (0.0, 0.0, 0.0)
    assert p.encoder_offsets == pytest.approx(tuple(math.radians(d) for d in (3.0, -2.0, 1.5)))
    # the config's own device.file, and a key that disagrees with the file is named
    assert parse_config({"device": {"file": str(device_file)}}).node_base == 0x230
    with pytest.raises(ConfigError, match="'device.node_base'.*disagrees"):
        parse_config({"device": {"file": str(device_file), "node_base": 0x100}})
    with pytest.raises(ConfigError, match="'--device'.*no/such.toml"):
        parse_config({}, "<t>", "no/such.toml")


def test_the_client_subtracts_the_encoder_offsets() -> None:
    import can

    a, b = can.Bus(interface="virtual", channel="offs"), can.Bus(interface="virtual", channel="offs")
    try:
        off = (0.1, -0.2, 0.3)
        client = DeviceClient(b, encoder_bits=16, offsets=off)
        counts = (1000, -2000, 3000)
        a.send(can.Message(arbitration_id=0x101, is_extended_id=False,
                           data=encode_encoder(EncoderSample(counts, 0, 0))))
        assert client.wait_encoder(1.0)
        half = math.pi / 65536  # the half-count the host decode adds back
        want = [c * RAD_PER_COUNT + half - o for c, o in zip(counts, off, strict=True)]
        assert client.theta == pytest.approx(want, abs=1e-15)
    finally:
        a.shutdown()
        b.shutdown()


def test_emulator_and_daemon_on_one_device_file_agree_on_the_angles(device_file, monkeypatch) -> None:
    """The truth's encoders read θ + offsets (12 bits, node base 0x230); the daemon, told the same
    file, decodes θ back to within its quantisation (half a count, plus the HIL kit's unknown
    sub-count stagger of up to 2/3): offsets it did not know would be off by degrees."""
    from estimator.sensing import Sensing
    from firmware_sim.emulator import Emulator

    dev_params = load_device(device_file).params.without_gravity()
    orig = Emulator.__init__

    def on_the_device(self, *a, **kw):  # the HIL kit's emulator, on the device file's parameters
        orig(self, *a, **{**kw, "params": dev_params})

    monkeypatch.setattr(Emulator, "__init__", on_the_device)
    run = run_daemon(HilOptions(interface="virtual"), 1, observer="jkf", n_cycles=300,
                     sensing=Sensing("encoder_kalman", 12), node_base=0x230,
                     config={"device": {"file": str(device_file)}})
    assert run.truth is not None and run.daemon.client.ids == NodeIds(0x230)
    err = np.abs(run.telemetry["theta"] - run.truth["theta"][:300])
    lsb = 2 * math.pi / 4096
    assert err.max() <= (0.5 + 2 / 3) * lsb + 1e-12 and run.summary["cycles"] == 300


@pytest.mark.parametrize("cmd", [["daemon", "--interface", "virtual", "--channel", "dv-bad"],
                                 ["sim", "--interface", "virtual", "--channel", "dv-bad"],
                                 ["report", "--scenarios", "1", "--quiet"],
                                 ["replay", "no-such.blf"],
                                 ["demo", "--scenarios", "1"],
                                 ["device", "show"]])
def test_a_bad_device_file_is_one_line_and_exit_2(tmp_path, cmd) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[inertia]\nm_b = -0.016\n")
    p = subprocess.run([sys.executable, "-m", "tools.cli", *cmd, "--device", str(bad)], capture_output=True,
                       text=True, cwd=tmp_path, timeout=120, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1, (cmd, p.stderr)
    assert "'inertia.m_b'" in lines[0] and "bad.toml" in lines[0]
    assert not any(tmp_path.glob("haptics-demo-*"))  # the demo stopped before making its folder


def test_report_with_a_device_file_runs_the_host_on_it(tmp_path, device_file) -> None:
    import json

    out = tmp_path / "r.json"
    f = tmp_path / "s.toml"
    f.write_text('[[scenario]]\nid = "x"\nduration = 0.2\nforce.z = [{ type = "sine", amplitude = 0.4, '
                 'frequency = 3.0 }]\n')
    assert main(["report", "--scenario-file", str(f), "--estimators", "jkf", "--sensing", "encoder_kalman",
                 "--device", str(device_file), "--json", str(out), "--quiet"]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["encoder_bits"] == 12 and row["plant_mismatch"] == {}  # the device's resolution; matched


def test_haptics_sim_takes_its_node_base_from_the_device_file(device_file) -> None:
    p = subprocess.run([sys.executable, "-m", "tools.cli", "sim", "--interface", "virtual", "--channel",
                        "dv-sim", "--device", str(device_file), "--lockstep", "--lockstep-timeout", "0.001",
                        "--duration", "0.02", "--status-every", "0"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "node base 0x230" in p.stdout and "k=20" in p.stdout
