"""Brake watchdog over a `virtual` bus in lockstep, so it is exact to the sample.

Design (firmware_sim/brake_node.py): with the last accepted command answering ENCODER sample k,
samples k+1 … k+W−1 hold its setpoint and the coil currents are zero from sample k+W on
(W = watchdog period / 1 ms). The trip sets FAULT_WATCHDOG, the heartbeat says FAULT at once, and
the next valid command recovers in the sample it answers.
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from driver.protocol import (
    FAULT_WATCHDOG,
    NODE_FAULT,
    NODE_OPERATIONAL,
    WATCHDOG_EXPIRED,
    WATCHDOG_OK,
    WATCHDOG_WAITING,
    BrakeCommand,
    NodeIds,
    decode_brake_status,
    decode_encoder,
    decode_heartbeat,
    encode_brake_cmd,
)
from firmware_sim.emulator import Emulator

IDS = NodeIds(0x100)
BOOT = 2
SET = (0.05, 0.10, 0.15)  # A


def drain(host: can.BusABC) -> list[can.Message]:
    out = []
    while (m := host.recv(0)) is not None:
        out.append(m)
    return out


@pytest.mark.parametrize("period, W", [(0.005, 5), (0.003, 3)])
def test_watchdog_zeroes_at_exactly_k_plus_w_and_recovers(bus_pair, period: float, W: int) -> None:
    dev, host = bus_pair
    emu = Emulator(dev, 1, clock="lockstep", lockstep_timeout=0.0, watchdog=period, boot_samples=BOOT)
    emu.begin()
    k_last, k_resume, n = 30, 50, 70
    counter = 0
    log: list[tuple[int, can.Message]] = []  # (sample the frame was received after, frame)
    enc_counters = []
    for k in range(n):
        for m in drain(host):
            log.append((k, m))
            if m.arbitration_id == IDS.encoder:
                enc_counters.append(decode_encoder(bytes(m.data)).counter)
        if k <= k_last or k >= k_resume:
            host.send(can.Message(arbitration_id=IDS.brake_cmd, is_extended_id=False,
                                  data=encode_brake_cmd(BrakeCommand(SET, counter))))
            counter = (counter + 1) & 0xFF
        emu.run_for(1)
    for m in drain(host):
        log.append((n, m))
    assert enc_counters == list(range(n))  # lockstep: one encoder sample per step
    cur = emu.truth()["currents"]
    assert cur.shape == (n, 3)
    on = np.array(SET)
    # commands answering samples 0..BOOT-1 arrive while the node boots: ignored, zero current
    assert np.all(cur[:BOOT] == 0.0)
    np.testing.assert_allclose(cur[BOOT:k_last + 1], np.tile(on, (k_last + 1 - BOOT, 1)), atol=1e-4)
    # held for W-1 samples after the last command, zero at exactly k_last + W
    np.testing.assert_allclose(cur[k_last + 1:k_last + W], np.tile(on, (W - 1, 1)), atol=1e-4)
    assert np.all(cur[k_last + W:k_resume] == 0.0)
    # recovery: the first command after the pause is applied in the sample it answers
    np.testing.assert_allclose(cur[k_resume:], np.tile(on, (n - k_resume, 1)), atol=1e-4)
    # ... and the plant feels it: brake torque magnitudes follow the currents
    u = emu.truth()["u"]
    assert np.all(u[k_last + W:k_resume] == 0.0) and np.all(u[k_last + 1:k_last + W] > 0.0)

    trip_seen = k_last + W + 1  # frames of tick j are received before host step j+1
    hb = [(k, decode_heartbeat(bytes(m.data)).state) for k, m in log
          if m.arbitration_id == IDS.heartbeat_brake]
    fault_hb = [k for k, s in hb if s == NODE_FAULT]
    assert fault_hb and fault_hb[0] == trip_seen  # announced at once, not at the next 10 Hz slot
    assert [k for k, s in hb if s == NODE_OPERATIONAL and k > trip_seen][0] == k_resume + 1
    st = [(k, decode_brake_status(bytes(m.data))) for k, m in log if m.arbitration_id == IDS.brake_status]
    for k, s in st:
        expired = trip_seen <= k <= k_resume
        assert bool(s.faults & FAULT_WATCHDOG) == expired, (k, s)
        assert s.watchdog == (WATCHDOG_EXPIRED if expired else WATCHDOG_OK if k > BOOT else WATCHDOG_WAITING)
        if expired:
            assert s.currents == (0.0, 0.0, 0.0)
    assert emu.brake.trips == 1
    assert emu.brake.rejected_total == 0


def test_watchdog_trips_again_after_each_pause(bus_pair) -> None:
    dev, host = bus_pair
    emu = Emulator(dev, 1, lockstep_timeout=0.0, boot_samples=1)
    emu.begin()
    counter = 0
    for k in range(100):
        drain(host)
        if (k // 20) % 2 == 0:  # 20 samples on, 20 off
            host.send(can.Message(arbitration_id=IDS.brake_cmd, is_extended_id=False,
                                  data=encode_brake_cmd(BrakeCommand(SET, counter))))
            counter = (counter + 1) & 0xFF
        emu.run_for(1)
    assert emu.brake.trips == 2  # the pauses at 20..39 and 60..79
    cur = emu.truth()["currents"][:, 0]
    zero = np.flatnonzero(cur == 0.0)
    # zero only during boot and from 5 samples into each pause to its end
    assert set(zero) == {0} | set(range(19 + 5, 40)) | set(range(59 + 5, 80)) | set(range(99 + 5, 100))
