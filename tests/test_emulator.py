"""The emulator on a `virtual` bus: lockstep pacing and determinism, truth vs frames, real time, faults."""

from __future__ import annotations

import itertools
import math
import time

import can
import numpy as np
import pytest
from conftest import virtual_pair

from driver.protocol import (
    NODE_FAULT,
    BrakeCommand,
    NodeIds,
    counts_to_rad,
    decode_encoder,
    decode_heartbeat,
    decode_truth,
    encode_brake_cmd,
)
from estimator.params import PAPER
from estimator.scenario import Scenario
from estimator.waveforms import Axis, Profile3, Step
from firmware_sim.emulator import Emulator

_chan = itertools.count()


def send_cmd(host: can.BusABC, ids: NodeIds, currents, counter: int) -> None:
    host.send(can.Message(arbitration_id=ids.brake_cmd, is_extended_id=False,
                          data=encode_brake_cmd(BrakeCommand(tuple(currents), counter & 0xFF))))


def recv_id(host: can.BusABC, can_id: int, timeout: float = 5.0, keep: list | None = None) -> can.Message:
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        m = host.recv(left)
        if m is None:
            break
        if keep is not None:
            keep.append(m)
        if m.arbitration_id == can_id:
            return m
    raise AssertionError(f"no frame 0x{can_id:X} within {timeout} s")


def drain(bus: can.BusABC) -> int:
    """Throw away every frame already received; returns how many."""
    return sum(1 for _ in iter(lambda: bus.recv(0.0), None))


def currents_for(i: int) -> tuple[float, float, float]:
    return (0.02 * (i % 7), 0.03 * (i % 5), 0.01 * (i % 11))


def lockstep_run(dev, host, n: int, ids: NodeIds) -> tuple[list[bytes], Emulator]:
    """Threaded emulator, host answering every ENCODER frame; returns the N+1 encoder payloads."""
    emu = Emulator(dev, 2, ids=ids, clock="lockstep", lockstep_timeout=5.0, truth_frames=True)
    emu.start()
    try:
        payloads = []
        for i in range(n):
            payloads.append(bytes(recv_id(host, ids.encoder).data))
            send_cmd(host, ids, currents_for(i), i)
        payloads.append(bytes(recv_id(host, ids.encoder).data))
        time.sleep(0.05)
        assert emu.k == n  # it waits for command n, which never comes
    finally:
        emu.stop()
    assert not emu.running and emu.thread_error is None
    return payloads, emu


def test_lockstep_n_commands_give_n_samples_deterministically(bus_pair) -> None:
    dev, host = bus_pair
    ids = NodeIds(0x240)
    n = 300
    a, emu = lockstep_run(dev, host, n, ids)
    assert len(a) == n + 1
    assert [decode_encoder(p).counter for p in a] == [i % 256 for i in range(n + 1)]
    assert emu.clock.stats.timeouts == 0
    assert emu.k == n  # stop() broke the wait without stepping
    dev2, host2 = virtual_pair("emu")
    try:
        b, _ = lockstep_run(dev2, host2, n, ids)
    finally:
        dev2.shutdown()
        host2.shutdown()
    assert a == b
    # the device reacts to the host: the motion is not that of an unbraked run
    assert len({p[:6] for p in a}) > 10


def test_frames_agree_with_the_recorded_truth(bus_pair) -> None:
    dev, host = bus_pair
    ids = NodeIds()
    emu = Emulator(dev, 2, ids=ids, lockstep_timeout=0.0, truth_frames=True, boot_samples=1)
    emu.begin()
    got: list[can.Message] = []
    for i in range(200):
        send_cmd(host, ids, (0.1, 0.1, 0.1), i)
        emu.run_for(1)
    while (m := host.recv(0)) is not None:
        got.append(m)
    enc = [decode_encoder(bytes(m.data)) for m in got if m.arbitration_id == ids.encoder]
    tru = [decode_truth(bytes(m.data)) for m in got if m.arbitration_id == ids.truth]
    tr = emu.truth()
    assert len(tr["t"]) == 200 and len(enc) == 201 and len(tru) == 201  # samples 0..200
    np.testing.assert_allclose(tr["t"], np.arange(200) * 1e-3, atol=1e-12)
    lsb = 2 * math.pi / 2**PAPER.encoder_bits
    # ENCODER k is θ(t_k) = truth row k; floor quantisation: decoded ∈ (θ − LSB, θ]
    for k in range(200):
        s = enc[k]
        assert s.counter == k % 256
        for j in range(3):
            err = math.remainder(tr["theta"][k, j] - counts_to_rad(s.counts[j]), 2 * math.pi)
            assert -1e-12 <= err < lsb
        assert tru[k].counter == s.counter
        np.testing.assert_allclose(tru[k].force, tr["F_user"][k], atol=0.6e-3)
    # the brakes only dissipate and never exceed their magnitude; a sliding joint gets all of it
    tau, qd, u = tr["tau_brake"], tr["theta_dot"], tr["u"]
    # against the rate at the step's end: a joint that stops within a step is held from its start
    # (the plant removes its velocity first), then |τ| ≤ u holds it; a held θ̇ is ≈ 1e-16, not 0
    assert np.all(tau[:-1] * qd[1:] <= 1e-12)
    assert np.all(np.abs(tau) <= u + 1e-12)
    a, b = qd[:-1], qd[1:]
    sliding = (a * b > 0) & (np.abs(a) > 0.05) & (np.abs(b) > 0.05)  # moving through the whole step
    assert sliding.sum() > 50
    np.testing.assert_allclose(np.abs(tau[:-1])[sliding], u[:-1][sliding])
    np.testing.assert_allclose(u[5:], 0.1 * PAPER.brake_max_torque / PAPER.brake_max_current)


def test_brakes_dissipate_energy() -> None:
    def kinetic_after(current: float) -> float:
        dev, host = virtual_pair("emu")
        try:
            emu = Emulator(dev, 1, lockstep_timeout=0.0, boot_samples=1)
            emu.begin()
            for i in range(300):
                send_cmd(host, NodeIds(), (current,) * 3, i)
                emu.run_for(1)
            return emu.plant.kinetic_energy()
        finally:
            dev.shutdown()
            host.shutdown()

    free, braked = kinetic_after(0.0), kinetic_after(0.02)
    assert free > 0 and braked < 0.5 * free


def test_workspace_exit_is_reported_not_clamped(bus_pair) -> None:
    dev, host = bus_pair
    ids = NodeIds()
    push = Scenario(id="push", name="push out", duration=1.0,
                    force=Profile3(z=Axis((Step(amplitude=30.0),))))
    emu = Emulator(dev, push, ids=ids, lockstep_timeout=0.0, boot_samples=1)
    emu.run_for(400)
    assert emu.error is not None
    k_fail = len(emu.truth()["t"])
    assert 0 < k_fail < 400
    frames = []
    while (m := host.recv(0)) is not None:
        frames.append(m)
    n_enc = sum(m.arbitration_id == ids.encoder for m in frames)
    assert n_enc == k_fail + 1  # samples 0..k_fail were sent, none after the fault
    states = {m.arbitration_id: decode_heartbeat(bytes(m.data)).state for m in frames
              if m.arbitration_id in (ids.heartbeat_encoder, ids.heartbeat_brake)}
    assert states == {ids.heartbeat_encoder: NODE_FAULT, ids.heartbeat_brake: NODE_FAULT}
    z = emu.truth()["x"][:, 2]
    assert z.max() > 0.13  # it really went somewhere, nothing held it back
    assert emu.stats()["error"]


def test_realtime_clock_keeps_about_1khz(bus_pair) -> None:
    dev, host = bus_pair
    ids = NodeIds()
    emu = Emulator(dev, 1, ids=ids, clock="realtime")
    n = 0
    t0 = time.monotonic()
    emu.start()
    try:
        while time.monotonic() - t0 < 1.0:
            m = host.recv(0.1)
            if m is not None and m.arbitration_id == ids.encoder:
                n += 1
                send_cmd(host, ids, (0.0, 0.0, 0.0), n)
    finally:
        emu.stop()
    wall = time.monotonic() - t0
    st = emu.clock.stats
    assert emu.thread_error is None
    # very loose: a loaded 2-core VM; the grid is absolute, so the count tracks the wall clock
    assert 0.5 * wall * 1000 < emu.k < 1.1 * wall * 1000
    assert 0.5 * emu.k < n <= emu.k + 1
    assert st.cycles - emu.k in (0, 1)  # stop() may end a wait without its tick


def test_two_devices_share_a_bus() -> None:
    name = f"emu-{next(_chan)}"
    buses = [can.Bus(interface="virtual", channel=name) for _ in range(3)]
    a_ids, b_ids = NodeIds(0x100), NodeIds(0x110)
    try:
        a = Emulator(buses[0], 1, ids=a_ids, lockstep_timeout=0.0, boot_samples=1)
        b = Emulator(buses[1], 1, ids=b_ids, lockstep_timeout=0.0, boot_samples=1)
        a.begin()
        b.begin()
        for i in range(50):
            send_cmd(buses[2], a_ids, (0.1, 0.1, 0.1), i)  # only device A is commanded
            a.run_for(1)
            b.run_for(1)
        assert a.brake.accepted == 49 and b.brake.accepted == 0 and b.brake.ignored == 0
        assert b.clock.stats.timeouts == 50 and a.clock.stats.timeouts == 0
        ids_seen = set()
        while (m := buses[2].recv(0)) is not None:
            ids_seen.add(m.arbitration_id)
        assert {a_ids.encoder, b_ids.encoder, a_ids.heartbeat_brake, b_ids.heartbeat_brake} <= ids_seen
    finally:
        for bus in buses:
            bus.shutdown()


def test_hysteresis_scenario_gets_the_particle_brake_and_status_shows_coil_lag(bus_pair) -> None:
    from driver.protocol import decode_brake_status
    from firmware_sim.brake import ParticleBrake

    dev, host = bus_pair
    ids = NodeIds()
    scn = Emulator(dev, 1).scenario.with_(hysteresis=True)
    emu = Emulator(dev, scn, ids=ids, lockstep_timeout=0.0, boot_samples=1)
    assert isinstance(emu.brake.brake, ParticleBrake) and emu.brake.brake.hysteresis
    assert not Emulator(dev, 1).brake.brake.hysteresis  # no hysteresis asked: the ideal brake
    emu.begin()
    status = {}
    for i in range(31):
        send_cmd(host, ids, (0.3, 0.3, 0.3), i)
        emu.run_for(1)
        while (m := host.recv(0)) is not None:
            if m.arbitration_id == ids.brake_status:
                status[i] = decode_brake_status(bytes(m.data)).currents
    # commands drive the coil from sample 1 on; the status of sample 20 follows 20 steps of a
    # first-order lag with τ = 20 ms: I = 0.3 A · (1 − e^(−20 ms / 20 ms))
    want = 0.3 * (1 - math.exp(-1.0))
    assert status[20] == pytest.approx((want,) * 3, abs=2e-4)
    assert status[30][0] == pytest.approx(0.3 * (1 - math.exp(-1.5)), abs=2e-4)



def test_a_samples_encoder_frame_leaves_before_the_brake_nodes_frames(bus_pair) -> None:
    # the host's cycle starts on ENCODER: the status and heartbeats of the same sample go after it
    dev, host = bus_pair
    ids = NodeIds()
    emu = Emulator(dev, 1, ids=ids, clock="lockstep", lockstep_timeout=0.0)
    emu.begin()
    with_status = periodic = 0
    state = None
    for _ in range(210):  # the brake node reports its status every 10 samples, heartbeats every 100
        drain(host)
        emu.run_for(1)
        sample = []
        while (m := host.recv(0.2 if not sample else 0.0)) is not None:
            sample.append(m)
        ids_ = [m.arbitration_id for m in sample]
        if sample[0].arbitration_id == ids.heartbeat_encoder:  # only a state change may go first
            new = decode_heartbeat(bytes(sample[0].data)).state
            assert new != state, [hex(a) for a in ids_]
            state, ids_ = new, ids_[1:]
        elif ids.heartbeat_encoder in ids_:
            periodic += 1
        assert ids_[0] == ids.encoder, [hex(a) for a in ids_]
        with_status += ids.brake_status in ids_
    assert with_status >= 15 and periodic >= 2


def test_the_realtime_emulator_collects_garbage_after_each_send(bus_pair) -> None:
    # `haptics sim` turns automatic collection off (a collection inside a send delayed frames):
    # the emulator must then collect gen 0 itself, in the slack after each sample's frames
    import gc

    from driver.bus.rt import GC_IDLE_THRESHOLD

    dev, host = bus_pair
    ids = NodeIds()
    emu = Emulator(dev, 1, ids=ids, clock="realtime")
    was = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        emu.start()
        t0 = time.monotonic()
        peak = 0
        while time.monotonic() - t0 < 0.5:
            m = host.recv(0.1)
            if m is not None and m.arbitration_id == ids.encoder:
                send_cmd(host, ids, (0.0, 0.0, 0.0), emu.k)
            peak = max(peak, gc.get_count()[0])
        emu.stop()
        ticks = emu.k
    finally:
        if was:
            gc.enable()
    assert emu.thread_error is None and ticks > 100
    # each tick allocates tens to hundreds of objects; without collections the count would pass
    # ticks × that, far above the idle threshold plus one tick's worth
    assert peak < 3 * GC_IDLE_THRESHOLD


def test_the_first_realtime_sample_compiles_nothing(monkeypatch, bus_pair) -> None:
    # loading the plant's compiled kernels took 15-40 ms on the first sample (late by that much):
    # begin() does it before the clock starts, so the first tick's numba dispatch finds them ready
    from numba.core.dispatcher import Dispatcher

    dev, _ = bus_pair
    emu = Emulator(dev, 3, clock="realtime")
    emu.begin()
    calls = []
    orig = Dispatcher._compile_for_args

    def counting(self, *args, **kw):
        calls.append(self.py_func.__qualname__)
        return orig(self, *args, **kw)

    monkeypatch.setattr(Dispatcher, "_compile_for_args", counting)
    emu._tick()
    assert calls == []
