"""The daemon in-process on `virtual`: lockstep with the emulator, stale data, missing node, RT fallback."""

from __future__ import annotations

import gc
import itertools
import math
import os
import sys
import threading
import time

import can
import numpy as np
import pytest
from conftest import free_port

from driver.bus import rt
from driver.client import NodeMissingError
from driver.config import parse_config
from driver.daemon import Daemon
from driver.protocol import (
    NODE_OPERATIONAL,
    EncoderSample,
    Heartbeat,
    NodeIds,
    decode_brake_cmd,
    encode_encoder,
    encode_heartbeat,
)
from driver.telemetry import FLAG_BOOT, FLAG_RESYNC
from estimator.kinematics import Kinematics
from estimator.params import HOME, PAPER
from estimator.sensing import Sensing
from firmware_sim.encoder_node import quantise, to_wire

_chan = itertools.count()
IDS = NodeIds()


def test_lockstep_with_the_emulator_controls_every_sample_and_records_it(hil_daemon) -> None:
    n = 600
    # the HIL plugin's lockstep harness (tools/hil), encoders mounted without offsets
    sensing = Sensing("encoder_kalman", encoder_bits=14, offsets_counts=(0, 0, 0))
    run = hil_daemon(3, n_cycles=n, sensing=sensing)
    if run.truth is None:
        pytest.skip("needs the in-process emulator's record (--hil-interface virtual or socketcan)")
    s, tel, truth = run.summary, run.telemetry, run.truth
    assert s["cycles"] == n and len(tel["t"]) == n and s["telemetry_dropped"] == 0
    # the device applied every command the daemon computed (after its boot), then the final zeros
    b = run.device_stats["brake"]
    assert b["accepted"] + b["ignored"] == n + run.daemon.client.zero_repeats
    assert b["ignored"] == 10  # the boot phase
    assert run.final_setpoint == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(truth["currents"][10:n], tel["current"][10:n], atol=1e-4)  # wire LSB
    assert np.max(tel["current"]) > 2e-3  # the controller did brake (S3 renders 0.1 N: ~5 mA)
    # TRUTH frames landed on their own rows (1 mN wire resolution)
    np.testing.assert_allclose(tel["F_true"], truth["F_user"][:n], atol=6e-4)
    # the decoded angles are the plant's within half a 14-bit count
    assert np.max(np.abs(tel["theta"] - truth["theta"][:n])) <= math.pi / (1 << 14) + 1e-12
    assert tel["flags"][0] == FLAG_BOOT | FLAG_RESYNC and np.all(tel["flags"][10:] == 0)
    np.testing.assert_allclose(tel["F_d"][:, 2], 0.1 * np.sin(2 * np.pi * tel["t"]), atol=1e-12)


class FakeDevice(threading.Thread):
    """Heartbeats + ENCODER frames of a moving handle at ~1 kHz with a silent gap; records commands."""

    def __init__(self, bus: can.BusABC, gap: tuple[float, float], run_for: float, brake_node: bool = True):
        super().__init__(daemon=True)
        self.bus, self.gap, self.run_for, self.brake_node = bus, gap, run_for, brake_node
        self.done = threading.Event()  # set by the test once the daemon has returned
        self.commands: list[tuple[float, tuple]] = []  # (time since start, currents)
        self.sent: list[float] = []
        self.t0 = 0.0
        kin = Kinematics(PAPER.without_gravity())
        self.th0 = kin.theta(*HOME)

    def run(self) -> None:
        data = encode_heartbeat(Heartbeat(NODE_OPERATIONAL, (0, 1, 0), 0))
        ids = (IDS.heartbeat_encoder, IDS.heartbeat_brake) if self.brake_node else (IDS.heartbeat_encoder,)
        hbs = [can.Message(arbitration_id=i, data=data, is_extended_id=False) for i in ids]
        self.t0 = t0 = time.monotonic()
        counter, i = 0, 0
        while (t := time.monotonic() - t0) < self.run_for or not self.done.wait(0):
            if i % 100 == 0:
                for m in hbs:
                    self.bus.send(m)
            if not self.gap[0] <= t < self.gap[1]:
                a = 0.05 * math.sin(2 * math.pi * 2.0 * t)  # a few degrees at 2 Hz: always moving
                th = (self.th0[0] + a, self.th0[1] - a, self.th0[2] + 0.5 * a)
                wire = tuple(to_wire(quantise(v, 14), 14) for v in th)
                self.bus.send(can.Message(arbitration_id=IDS.encoder, is_extended_id=False,
                                          data=encode_encoder(EncoderSample(wire, counter, 0))))
                counter = (counter + 1) & 0xFF
                self.sent.append(t)
            i += 1
            end = time.monotonic() + 0.001
            while (left := end - time.monotonic()) > 0:
                m = self.bus.recv(left)
                if m is not None and m.arbitration_id == IDS.brake_cmd:
                    self.commands.append((time.monotonic() - t0, decode_brake_cmd(bytes(m.data)).currents))


def test_stale_encoder_data_zeroes_the_brakes_says_why_and_resumes(bus_pair) -> None:
    dev, host = bus_pair
    stale = 0.03
    gap = (0.4, 1.0)  # s of device time with no ENCODER frames
    # jkf, not the default auto: the fake handle ignores the brakes, so auto (rightly) doubts the
    # joints' directions now and then and releases them (about 40 % of the commands before the gap in
    # some runs), which would make "was it braking?" a question about auto, not about the watchdog
    cfg = parse_config({"scene": {"type": "viscous", "b": 20.0}, "observer": {"kind": "jkf"},
                        "velocity": {"filter": "difference"},
                        "loop": {"stale_limit": stale, "status_every": 0.0}})
    lines: list[str] = []
    daemon = Daemon(host, cfg, status=lines.append)
    fake = FakeDevice(dev, gap, run_for=1.6)
    fake.start()
    s = daemon.run(duration=1.5)
    time.sleep(0.05)
    fake.done.set()
    fake.join()
    assert s["stale_events"] >= 1
    stale_lines = [x for x in lines if "STALE" in x]
    assert stale_lines and "no fresh encoder sample" in stale_lines[0] and f"limit {stale * 1e3:g} ms" in \
        stale_lines[0] and "brakes zero" in stale_lines[0]
    assert any("control resumed" in x for x in lines)
    cmds = fake.commands
    last_before = max(t for t in fake.sent if t < gap[0])
    first_after = min(t for t in fake.sent if t >= gap[1])
    before = [c for t, c in cmds if 0.2 < t < last_before]
    assert sum(max(c) > 0 for c in before) > 0.5 * len(before), lines  # braking the moving handle
    # within the limit (+ very generous slack: a loaded CI machine) of the last frame: zero, and zero
    # until the frames return
    zero_from = last_before + stale + 0.2
    in_gap = [c for t, c in cmds if zero_from < t < gap[1]]
    assert len(in_gap) > 20, "the timer fallback must keep commanding zero during the gap"
    assert all(c == (0.0, 0.0, 0.0) for c in in_gap)
    first_zero = next(t for t, c in cmds if t > last_before and c == (0.0, 0.0, 0.0))
    assert first_zero < zero_from, (first_zero - last_before, lines)
    after = [c for t, c in cmds if first_after + 0.05 < t < 1.45]
    assert sum(max(c) > 0 for c in after) > 0.5 * len(after), lines  # control resumed
    assert cmds[-1][1] == (0.0, 0.0, 0.0)  # shutdown


def test_a_silent_brake_node_is_named_and_the_brakes_still_end_at_zero(bus_pair) -> None:
    dev, host = bus_pair
    cfg = parse_config({"device": {"heartbeat_timeout": 0.3}, "velocity": {"filter": "difference"},
                        "loop": {"status_every": 0.0}})
    daemon = Daemon(host, cfg, status=None)
    fake = FakeDevice(dev, (9, 9), run_for=1.0, brake_node=False)
    fake.start()
    with pytest.raises(NodeMissingError, match=r"brake node \(CAN ID 0x109\) within 0.3 s"):
        daemon.run(duration=5.0)
    time.sleep(0.05)
    fake.done.set()
    fake.join()
    assert fake.commands and fake.commands[-1][1] == (0.0, 0.0, 0.0)
    assert daemon.mode == "stopped"


def test_rt_requests_that_are_refused_fall_back_with_warnings(monkeypatch) -> None:
    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    was, switch = gc.isenabled(), sys.getswitchinterval()
    st = rt.apply(priority=50, cpu=0, freeze=False)
    try:
        assert not gc.isenabled()  # the loop runs without the collector
        assert sys.getswitchinterval() == pytest.approx(rt.SWITCH_INTERVAL)
        assert not st.fifo and st.cpu is None
        text = " ".join(st.warnings)
        assert "SCHED_FIFO priority 50 refused" in text and "CPU affinity 0 refused" in text
    finally:
        rt.restore(st)
    assert gc.isenabled() == was and sys.getswitchinterval() == switch


def test_fifo_refusal_names_the_refusal_and_leaves_the_thread_as_it_was(monkeypatch) -> None:
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    assert "priority must be" in rt.fifo_refusal(100)  # outside 1..99: refused before asking
    answer = rt.fifo_refusal(10)  # None where permitted (root, CAP_SYS_NICE), else the kernel's word
    assert answer is None or (isinstance(answer, str) and answer)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before  # undone

    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    assert "Operation not permitted" in rt.fifo_refusal(10)


def test_idle_collect_runs_only_past_the_threshold() -> None:
    gc.collect()
    assert not rt.idle_collect(threshold=10**9)
    junk = [[] for _ in range(2000)]  # tracked containers raise the gen-0 count
    assert rt.idle_collect(threshold=100)
    del junk


def test_cli_without_a_device_names_the_node_exits_1_and_logs_the_zero_commands(tmp_path, capsys) -> None:
    from tools.cli import main

    cfg = tmp_path / "d.toml"
    cfg.write_text("[device]\nheartbeat_timeout = 0.2\n[velocity]\nfilter = \"difference\"\n")
    log = tmp_path / "bus.log"
    chan = f"cli-{next(_chan)}"
    rc = main(["daemon", "--interface", "virtual", "--channel", chan, "--config", str(cfg),
               "--log-can", str(log), "--app-port", str(free_port())])  # the endpoint starts and stops too
    cap = capsys.readouterr()
    assert rc == 1
    assert "no heartbeat from the encoder node (CAN ID 0x108) within 0.2 s" in cap.err
    assert "brakes at zero current" in cap.out
    # the in-process recorder (virtual bus) saw the shutdown's zero commands and closed the file
    frames = list(can.LogReader(str(log)))
    cmds = [decode_brake_cmd(bytes(m.data)) for m in frames if m.arbitration_id == IDS.brake_cmd]
    assert len(cmds) == 3 and all(c.currents == (0.0, 0.0, 0.0) for c in cmds)
