"""Brake-current node on its own (no bus): brake model, boot, clipping, status and heartbeat frames."""

from __future__ import annotations

import dataclasses

import pytest

from driver.protocol import (
    FAULT_OVERCURRENT,
    FAULT_REJECTED,
    NODE_BOOT,
    NODE_OPERATIONAL,
    WATCHDOG_OK,
    WATCHDOG_WAITING,
    BrakeCommand,
    NodeIds,
    decode_brake_status,
    decode_heartbeat,
    encode_brake_cmd,
)
from estimator.params import PAPER
from firmware_sim.brake_node import BrakeNode, LinearBrake

IDS = NodeIds(0x100)
DT = 1e-3


def cmd(currents, counter) -> bytes:
    return encode_brake_cmd(BrakeCommand(tuple(currents), counter))


def frames_by_id(frames):
    out: dict[int, list[bytes]] = {}
    for can_id, data in frames:
        out.setdefault(can_id, []).append(data)
    return out


def test_linear_brake_matches_the_paper_map_and_clips() -> None:
    p = dataclasses.replace(PAPER, brake_max_torque=0.3, brake_max_current=0.6)
    b = LinearBrake(p)
    # τ = 0.3 N·m · I / 0.6 A = 0.5 N·m/A · I, clipped to [0, 0.3]
    assert b.step((0.0, 0.2, 0.6), DT) == pytest.approx((0.0, 0.1, 0.3))
    assert b.step((1.5, -0.1, 0.59), DT) == pytest.approx((0.3, 0.0, 0.295))


def test_boot_ignores_commands_then_operational() -> None:
    node = BrakeNode(IDS, boot_samples=3)
    seen_states = []
    for k in range(6):
        verdict = node.handle_frame(IDS.brake_cmd, cmd((0.1, 0.1, 0.1), k))
        assert verdict == ("ignored" if k < 3 else "ok")
        _, _, frames = node.tick(DT)
        for data in frames_by_id(frames).get(IDS.heartbeat_brake, []):
            seen_states.append((k, decode_heartbeat(data).state))
    assert node.ignored == 3 and node.accepted == 3 and node.rejected_total == 0
    # BOOT heartbeat at once, OPERATIONAL announced the sample the boot ends
    assert seen_states == [(0, NODE_BOOT), (3, NODE_OPERATIONAL)]


def test_no_current_before_the_first_command() -> None:
    node = BrakeNode(IDS, boot_samples=1)
    for _ in range(20):
        cur, tau, _ = node.tick(DT)
        assert cur == (0.0, 0.0, 0.0) and tau == (0.0, 0.0, 0.0)
    assert node.watchdog == WATCHDOG_WAITING and node.trips == 0


def test_overcurrent_is_clipped_and_flagged() -> None:
    node = BrakeNode(IDS, PAPER, boot_samples=1, status_every=1)
    node.tick(DT)
    assert node.handle_frame(IDS.brake_cmd, cmd((1.2, 0.3, 0.0), 1)) == "ok"
    cur, tau, frames = node.tick(DT)
    assert cur == pytest.approx((PAPER.brake_max_current, 0.3, 0.0))
    k = PAPER.brake_max_torque / PAPER.brake_max_current
    assert tau == pytest.approx((PAPER.brake_max_torque, 0.3 * k, 0.0))
    st = decode_brake_status(frames_by_id(frames)[IDS.brake_status][0])
    assert st.faults & FAULT_OVERCURRENT and st.watchdog == WATCHDOG_OK
    assert st.currents == pytest.approx(cur, abs=1e-4)


def test_rejected_flag_lasts_until_the_next_status() -> None:
    node = BrakeNode(IDS, boot_samples=1, status_every=2)
    node.tick(DT)  # n=0 status
    bad = bytearray(cmd((0.1, 0.1, 0.1), 1))
    bad[0] ^= 0x01
    assert node.handle_frame(IDS.brake_cmd, bytes(bad)) == "checksum"
    node.tick(DT)  # n=1 no status
    _, _, frames = node.tick(DT)  # n=2 status with the flag
    assert decode_brake_status(frames_by_id(frames)[IDS.brake_status][0]).faults & FAULT_REJECTED
    node.tick(DT)
    _, _, frames = node.tick(DT)  # n=4: nothing rejected since the last status
    assert not decode_brake_status(frames_by_id(frames)[IDS.brake_status][0]).faults & FAULT_REJECTED
    can_id, data = node.heartbeat()  # the heartbeat counts rejections since boot
    assert can_id == IDS.heartbeat_brake and decode_heartbeat(data).rejected == 1


def test_status_and_heartbeat_rates() -> None:
    node = BrakeNode(IDS, boot_samples=1)
    counts = {IDS.brake_status: 0, IDS.heartbeat_brake: 0}
    for _ in range(1000):
        for can_id, _ in node.tick(DT)[2]:
            counts[can_id] += 1
    assert counts[IDS.brake_status] == 100  # 100 Hz
    assert counts[IDS.heartbeat_brake] == 10 + 1  # 10 Hz, plus the BOOT → OPERATIONAL announcement


def test_reboot_forgets_everything() -> None:
    node = BrakeNode(IDS, boot_samples=2)
    node.tick(DT)
    node.tick(DT)
    assert node.handle_frame(IDS.brake_cmd, cmd((0.2, 0.2, 0.2), 9)) == "ok"
    assert node.tick(DT)[0] == pytest.approx((0.2, 0.2, 0.2))
    node.reboot()
    assert node.state == NODE_BOOT and node.reboots == 1
    cur, _, frames = node.tick(DT)
    assert cur == (0.0, 0.0, 0.0)
    assert decode_heartbeat(frames_by_id(frames)[IDS.heartbeat_brake][0]).state == NODE_BOOT
    node.tick(DT)
    # the counter history is gone: counter 9 again is fresh
    assert node.handle_frame(IDS.brake_cmd, cmd((0.1, 0.1, 0.1), 9)) == "ok"


@pytest.mark.parametrize("kw", [{"watchdog_samples": 0}, {"boot_samples": 0}, {"status_every": 0}])
def test_bad_configuration_is_refused(kw) -> None:
    with pytest.raises(ValueError):
        BrakeNode(IDS, **kw)
