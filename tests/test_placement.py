"""Where the daemon, the emulator and the hub place themselves by default (driver/bus/placement.py)."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from driver.bus import placement

ROOT = Path(__file__).resolve().parents[1]


def test_shared_where_fifo_is_permitted(monkeypatch):
    monkeypatch.setattr(placement, "fifo_refusal", lambda prio: None)
    p = placement.choose("auto", cpus={0, 1, 2})
    assert (p.kind, p.loop_cpu, p.rt_priority, p.spin, p.sim_spin) == ("shared", 2, 10, 0.0, 0.0006)
    assert p.companion_cpus() == {2} and p.hub_priority == 11 and p.sim_priority == 0
    line = p.describe("daemon")
    assert "CPU 2" in line and "SCHED_FIFO 10" in line and "blocking" in line and "permitted" in line


def test_apart_where_fifo_is_refused_and_off_on_one_cpu(monkeypatch):
    monkeypatch.setattr(placement, "fifo_refusal", lambda prio: "Operation not permitted")
    p = placement.choose("auto", cpus={0, 1})
    assert (p.kind, p.loop_cpu, p.rt_priority, p.spin) == ("apart", 1, 0, 0.0009)
    assert p.companion_cpus() == {0} and p.hub_priority == 0 and p.sim_priority == 0
    assert "not permitted" in p.describe("sim") and "CPU 0" in p.describe("sim")
    assert placement.choose("auto", cpus={0}).kind == "off"
    with pytest.raises(ValueError, match="needs SCHED_FIFO.*not permitted"):
        placement.choose("shared", cpus={0, 1})
    assert placement.choose("off").companion_cpus() is None


def test_the_environment_sets_the_default(monkeypatch):
    monkeypatch.setenv(placement.ENV, "apart")
    assert placement.default_kind() == "apart"
    monkeypatch.setenv(placement.ENV, "nonsense")
    assert placement.default_kind() == "auto"


def _daemon_args(**kw) -> argparse.Namespace:
    base = {"config": None, "rt_priority": None, "cpu": None, "status_every": None, "node_base": None,
            "placement": None}
    return argparse.Namespace(**{**base, **kw})


def test_the_daemon_takes_the_placement_but_keeps_what_its_config_sets(monkeypatch, tmp_path):
    from tools.cli.daemon import _config

    monkeypatch.setattr(placement, "fifo_refusal", lambda prio: None)
    cfg = _config(_daemon_args(placement="auto"))
    assert (cfg.rt_priority, cfg.spin) == (10, 0.0) and cfg.cpu == max(os.sched_getaffinity(0))
    f = tmp_path / "d.toml"
    f.write_text("[loop]\nspin = 0.0002\n")
    args = _daemon_args(placement="auto", config=str(f), cpu=0)
    cfg = _config(args)
    assert cfg.spin == 0.0002 and cfg.cpu == 0 and cfg.rt_priority == 10  # file, command line, placement
    assert "kept from" in args.placement_line and "loop.spin" in args.placement_line
    cfg = _config(_daemon_args(placement="off"))
    assert (cfg.rt_priority, cfg.cpu, cfg.spin) == (0, None, 0.0003)  # the API's own defaults


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="needs Linux CPU affinity")
def test_a_hub_places_itself_as_its_first_lines_say():
    env = {**os.environ, placement.ENV: "auto"}
    hub = subprocess.Popen([sys.executable, "-m", "tools.cli", "hub", "--port", "0"], cwd=ROOT, env=env,
                           stdout=subprocess.PIPE, text=True)
    try:
        assert hub.stdout is not None
        hub.stdout.readline()
        line = hub.stdout.readline()
        m = re.search(r"placement (shared|apart|off): hub on (any CPU|CPU ([\d,]+))", line)
        assert m, line
        if m.group(3):
            assert os.sched_getaffinity(hub.pid) == {int(c) for c in m.group(3).split(",")}
        if "SCHED_FIFO 11" in line:
            assert os.sched_getscheduler(hub.pid) == os.SCHED_FIFO
    finally:
        hub.terminate()
        hub.wait(timeout=10)
