"""CAN bus load: worst-case bit-stuffed frame lengths, the protocol's steady-state schedule, captured logs.

Classical CAN frame length in bits, including the 3-bit interframe space (Davis et al. 2007, "Controller
Area Network (CAN) schedulability analysis: refuted, revisited and revised", eq. 1; docs/protocol.md):

    without stuffing  g + 8n + 13           g = 34 (11-bit ID) or 54 (29-bit ID), n data bytes
    worst case        g + 8n + 13 + floor((g + 8n - 1) / 4)

because only the g + 8n bits from SOF to the end of the CRC are stuffed, and at worst one stuff bit
follows the first 5 and then every 4 further bits. :func:`exact_bits` builds the real bit stream (CRC-15
included) and counts the stuff bits of one concrete frame; tests check the two against each other.

The schedule comes from the DBC's ``GenMsgCycleTime`` attributes (the single source of truth); the
simulator-only TRUTH frame is counted only when asked for (``truth=True``).

``python -m tools.buslog.busload [LOG ...] [--bitrate B] [--devices N]`` prints the schedule and
measured loads.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable
from pathlib import Path

import can
import cantools

from driver.protocol import DBC_PATH

BITRATE = 1_000_000
LOAD_LIMIT_PCT = 30.0


def unstuffed_bits(dlc: int, extended: bool = False) -> int:
    g = 54 if extended else 34
    return g + 8 * dlc + 13


def worst_case_bits(dlc: int, extended: bool = False) -> int:
    """Longest possible length on the wire of a classical data frame with ``dlc`` bytes."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classical CAN carries 0..8 data bytes, not {dlc}")
    g = 54 if extended else 34
    return g + 8 * dlc + 13 + (g + 8 * dlc - 1) // 4


def _crc15(bits: list[int]) -> int:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - k)) & 1 for k in range(width)]


def stuffed_stream(can_id: int, data: bytes, extended: bool = False) -> tuple[list[int], list[int]]:
    """(unstuffed, stuffed) bits from SOF to the end of the CRC of a classical data frame (0 = dominant)."""
    n = len(data)
    if n > 8:
        raise ValueError(f"classical CAN carries 0..8 data bytes, not {n}")
    if extended:  # SOF, base ID, SRR=1, IDE=1, ID extension, RTR=0, r1, r0, DLC
        head = [0] + _bits(can_id >> 18, 11) + [1, 1] + _bits(can_id & 0x3FFFF, 18) + [0, 0, 0]
    else:  # SOF, ID, RTR=0, IDE=0, r0
        head = [0] + _bits(can_id, 11) + [0, 0, 0]
    body = head + _bits(n, 4) + [bit for byte in data for bit in _bits(byte, 8)]
    body += _bits(_crc15(body), 15)
    out: list[int] = []
    run, last = 0, None
    for b in body:
        out.append(b)
        if b == last:
            run += 1
        else:
            run, last = 1, b
        if run == 5:  # insert the complement; it starts a new run of length 1
            out.append(1 - b)
            run, last = 1, 1 - b
    return body, out


def exact_bits(can_id: int, data: bytes, extended: bool = False) -> int:
    """Length on the wire of this exact data frame: real CRC-15, real stuff bits, + 3-bit IFS."""
    return len(stuffed_stream(can_id, data, extended)[1]) + 13  # CRC delim, ACK 2, EOF 7, IFS 3


def schedule(truth: bool = False, dbc: str | Path = DBC_PATH) -> list[tuple[str, int, float]]:
    """(message name, DLC, frames per second) of the steady state, from the DBC cycle times."""
    db = cantools.database.load_file(str(dbc))
    out = []
    for m in db.messages:
        if not m.cycle_time or (m.name == "TRUTH" and not truth):
            continue
        out.append((m.name, m.length, 1000.0 / m.cycle_time))
    return out


def schedule_load(bitrate: int = BITRATE, truth: bool = False, devices: int = 1) -> dict:
    """Worst-case and unstuffed load of the steady-state schedule (``devices`` devices on one bus)."""
    rows = schedule(truth)
    worst = sum(rate * worst_case_bits(dlc) for _, dlc, rate in rows) * devices
    best = sum(rate * unstuffed_bits(dlc) for _, dlc, rate in rows) * devices
    return {
        "frames_per_s": sum(rate for _, _, rate in rows) * devices,
        "bits_per_s_worst": worst,
        "load_pct_worst": 100.0 * worst / bitrate,
        "load_pct_unstuffed": 100.0 * best / bitrate,
        "frames": {name: {"dlc": dlc, "rate_hz": rate, "worst_bits": worst_case_bits(dlc)}
                   for name, dlc, rate in rows},
    }


def measured_load(messages: Iterable[can.Message], bitrate: int = BITRATE) -> dict:
    """Load of captured traffic: frames per second × their (worst-case / exact) stuffed length."""
    n = worst = exact = 0
    t_first = t_last = None
    for m in messages:
        if m.is_error_frame or m.is_remote_frame:
            continue
        data = bytes(m.data)
        n += 1
        worst += worst_case_bits(len(data), m.is_extended_id)
        exact += exact_bits(m.arbitration_id, data, m.is_extended_id)
        t_first = m.timestamp if t_first is None else t_first
        t_last = m.timestamp
    if n < 2 or t_last is None or t_first is None or t_last <= t_first:
        raise ValueError(f"need at least two frames spanning some time to measure a load (got {n})")
    # n frames span n-1 gaps: scale to a rate over the span, counting one frame per mean gap
    span = (t_last - t_first) * n / (n - 1)
    return {
        "frames": n,
        "duration_s": span,
        "frames_per_s": n / span,
        "load_pct_worst": 100.0 * worst / span / bitrate,
        "load_pct_exact": 100.0 * exact / span / bitrate,
    }


def measured_load_file(path: str | Path, bitrate: int = BITRATE) -> dict:
    return measured_load(can.LogReader(str(path)), bitrate)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.buslog.busload", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="*", metavar="LOG", help="captured logs to measure")
    ap.add_argument("--bitrate", type=int, default=BITRATE)
    ap.add_argument("--devices", type=int, default=1, help="devices sharing the bus")
    args = ap.parse_args(argv)
    for truth in (False, True):
        s = schedule_load(args.bitrate, truth=truth, devices=args.devices)
        print(f"schedule{' + TRUTH (debug)' if truth else ''}: {s['frames_per_s']:.0f} frames/s, "
              f"{s['load_pct_unstuffed']:.1f} % unstuffed, {s['load_pct_worst']:.1f} % worst case "
              f"of {args.bitrate / 1e6:g} Mbit/s")
    for log in args.logs:
        try:
            m = measured_load_file(log, args.bitrate)
        except (OSError, ValueError) as e:
            print(f"{log}: {e}", file=sys.stderr)
            return 1
        print(f"{log}: {m['frames']} frames in {m['duration_s']:.3f} s = {m['frames_per_s']:.0f} frames/s, "
              f"{m['load_pct_exact']:.1f} % exact, {m['load_pct_worst']:.1f} % worst case")
    return 0


if __name__ == "__main__":
    sys.exit(main())
