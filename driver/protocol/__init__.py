"""The passive-haptics wire protocol: the DBC (single source of truth) and its hot-path codec.

Imports nothing else of the project, so both the device emulator and the host driver can use it.
"""

from __future__ import annotations

from pathlib import Path

from .codec import (
    CURRENT_CMD_MAX,
    CURRENT_LSB,
    DLC_BRAKE_CMD,
    DLC_BRAKE_STATUS,
    DLC_ENCODER,
    DLC_HEARTBEAT,
    DLC_TRUTH,
    ENC_STATUS_GLITCH,
    ENC_STATUS_OK,
    ENC_STATUS_REBOOT,
    FAULT_CONFLICT,
    FAULT_OVERCURRENT,
    FAULT_REJECTED,
    FAULT_WATCHDOG,
    FORCE_LSB,
    NODE_BOOT,
    NODE_FAULT,
    NODE_OPERATIONAL,
    RAD_PER_COUNT,
    WATCHDOG_EXPIRED,
    WATCHDOG_OK,
    WATCHDOG_WAITING,
    WIRE_BITS,
    WIRE_COUNTS_PER_REV,
    BrakeCommand,
    BrakeStatus,
    EncoderSample,
    FrameError,
    Heartbeat,
    NodeIds,
    Truth,
    counter_is_fresh,
    counts_to_rad,
    crc8_j1850,
    decode_angles,
    decode_brake_cmd,
    decode_brake_status,
    decode_encoder,
    decode_heartbeat,
    decode_truth,
    decode_wire,
    encode_brake_cmd,
    encode_brake_status,
    encode_encoder,
    encode_heartbeat,
    encode_truth,
    rad_to_counts,
)

#: the DBC file describing every frame (IDs for the default node base 0x100)
DBC_PATH: Path = Path(__file__).with_name("passive_haptics.dbc")

__all__ = [
    "DBC_PATH", "CURRENT_CMD_MAX", "CURRENT_LSB", "DLC_BRAKE_CMD", "DLC_BRAKE_STATUS", "DLC_ENCODER",
    "DLC_HEARTBEAT", "DLC_TRUTH", "ENC_STATUS_GLITCH", "ENC_STATUS_OK", "ENC_STATUS_REBOOT",
    "FAULT_CONFLICT", "FAULT_OVERCURRENT", "FAULT_REJECTED", "FAULT_WATCHDOG", "FORCE_LSB", "NODE_BOOT",
    "NODE_FAULT",
    "NODE_OPERATIONAL", "RAD_PER_COUNT", "WATCHDOG_EXPIRED", "WATCHDOG_OK", "WATCHDOG_WAITING",
    "WIRE_BITS", "WIRE_COUNTS_PER_REV", "BrakeCommand", "BrakeStatus", "EncoderSample", "FrameError",
    "Heartbeat", "NodeIds", "Truth", "counter_is_fresh", "counts_to_rad", "crc8_j1850", "decode_angles",
    "decode_brake_cmd", "decode_brake_status", "decode_encoder", "decode_heartbeat", "decode_truth",
    "decode_wire", "encode_brake_cmd", "encode_brake_status", "encode_encoder", "encode_heartbeat",
    "encode_truth", "rad_to_counts",
]
