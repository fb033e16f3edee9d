"""On a real SocketCAN channel: the brake watchdog zeroes the currents at exactly the specified sample.

Emulator and host are two sockets on the channel, in lockstep. Expected values come from the watchdog
specification (firmware_sim/brake_node.py docstring), not from the code: with the last command
answering ENCODER k, the setpoint is held through sample k+W-1 and the currents are zero from k+W
(W = 5 ms / 1 ms), FAULT_WATCHDOG + EXPIRED in BRAKE_STATUS and a FAULT heartbeat in that same sample;
the first command after the pause is applied in the sample it answers.
"""

from __future__ import annotations

import numpy as np
import pytest

from driver.protocol import (
    FAULT_WATCHDOG,
    NODE_FAULT,
    NODE_OPERATIONAL,
    WATCHDOG_EXPIRED,
    WATCHDOG_OK,
    NodeIds,
    decode_brake_status,
    decode_heartbeat,
)
from firmware_sim.emulator import Emulator
from socketcan.lockstep_host import LockstepHost

pytestmark = pytest.mark.socketcan

IDS = NodeIds(0x200)  # not the default base: a developer's `haptics sim` on vcan0 does not interfere
SET = (0.05, 0.10, 0.15)  # A
BOOT, W = 2, 5
K_LAST, K_RESUME, N = 15, 34, 45  # host answers 0..K_LAST and K_RESUME..N-1, silent in between


def test_watchdog_zeroes_currents_at_k_plus_w(socketcan_bus) -> None:
    dev = socketcan_bus(can_filters=[{"can_id": IDS.brake_cmd, "can_mask": 0x7FF}])
    host_bus = socketcan_bus(can_filters=[{"can_id": IDS.base, "can_mask": 0x7F0}])
    emu = Emulator(dev, 1, ids=IDS, watchdog=W * 1e-3, boot_samples=BOOT)
    host = LockstepHost(emu, host_bus, IDS)
    for k in range(N):
        host.step(k, SET if k <= K_LAST or k >= K_RESUME else None)
    host.finish(N)

    silent = K_RESUME - K_LAST - 1
    assert emu.clock.stats.timeouts == silent  # every answered sample was paced by a command from the bus
    assert emu.brake.rejected_total == 0 and emu.brake.trips == 1
    cur = emu.truth()["currents"]
    on = np.tile(SET, (N, 1))
    trip = K_LAST + W
    assert np.all(cur[:BOOT] == 0.0)  # commands while the node boots are ignored
    np.testing.assert_allclose(cur[BOOT:trip], on[BOOT:trip], atol=1e-4)  # held W-1 samples after the last
    assert np.all(cur[trip:K_RESUME] == 0.0)
    np.testing.assert_allclose(cur[K_RESUME:], on[K_RESUME:], atol=1e-4)
    assert np.all(emu.truth()["u"][trip:K_RESUME] == 0.0)  # the plant feels no brake torque

    # what the host saw on the bus, per device tick
    hb = [(t, decode_heartbeat(bytes(m.data)).state) for t, m in host.frames
          if m.arbitration_id == IDS.heartbeat_brake]
    assert [t for t, s in hb if s == NODE_FAULT][0] == trip  # announced in the tripping sample
    assert [t for t, s in hb if s == NODE_OPERATIONAL and t > trip][0] == K_RESUME
    st = [(t, decode_brake_status(bytes(m.data))) for t, m in host.frames
          if m.arbitration_id == IDS.brake_status]
    expired = [s for t, s in st if trip <= t < K_RESUME]
    assert expired, "no BRAKE_STATUS frame during the pause"
    for s in expired:
        assert s.watchdog == WATCHDOG_EXPIRED and s.faults & FAULT_WATCHDOG and s.currents == (0.0, 0.0, 0.0)
    for t, s in st:
        if BOOT < t < trip or t >= K_RESUME:
            assert s.watchdog == WATCHDOG_OK and not s.faults & FAULT_WATCHDOG, (t, s)
            np.testing.assert_allclose(s.currents, SET, atol=1e-4)
