"""``haptics decode FILE [--csv] [--dbc PATH] [--node-base ID]``: print a CAN log's decoded signals.

Reads any format python-can's ``can.LogReader`` reads (.asc, .blf, .log, .csv, .trc, .mf4 with asammdf).
Each frame becomes one row of an aligned table: time, ID, message name, then ``signal=value unit``
cells; frames whose ID the DBC does not know are shown raw (``data=...``), and frames the DBC cannot
decode (wrong length) say so. BRAKE_CMD rows whose CRC-8 is wrong are flagged. ``--csv`` prints
one row per signal instead (``timestamp,channel,id,message,signal,value,unit``), easy to pivot.
``--node-base`` maps the IDs of a device at another node base onto the DBC's default IDs.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Iterator
from pathlib import Path

import can
import cantools

from driver.bus.transport import parse_int
from driver.protocol import DBC_PATH, NodeIds, crc8_j1850


def add_parser(sub) -> None:
    p = sub.add_parser("decode", help="print the decoded signals of a CAN log (table or CSV)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="log file (.asc, .blf, .log, .csv, .trc, ...)")
    p.add_argument("--csv", action="store_true", help="CSV, one row per signal, instead of the table")
    p.add_argument("--dbc", default=str(DBC_PATH), metavar="PATH",
                   help="database (default: the project's DBC)")
    p.add_argument("--node-base", type=parse_int, default=None, metavar="ID",
                   help="node base of the device that was recorded (default 0x100, the DBC's)")
    p.set_defaults(func=run)


class Decoder:
    """DBC lookup + decoding of one frame into (name, [(signal, value, unit)], note)."""

    def __init__(self, dbc: str | Path, node_base: int | None = None) -> None:
        self.db = cantools.database.load_file(str(dbc))
        self.ids = NodeIds(node_base) if node_base is not None else None
        self._brake_cmd = NodeIds().brake_cmd if Path(dbc).resolve() == DBC_PATH.resolve() else None

    def decode(self, msg: can.Message) -> tuple[str, list[tuple[str, object, str]], str]:
        data = bytes(msg.data)
        if msg.is_error_frame:
            return "(error frame)", [], f"data={data.hex().upper()}"
        if msg.is_remote_frame:
            return "(remote frame)", [], f"dlc={msg.dlc}"
        can_id = msg.arbitration_id
        if self.ids is not None and not msg.is_extended_id:
            can_id = self.ids.to_default(can_id)
        try:
            m = self.db.get_message_by_frame_id(can_id)
        except KeyError:
            return "(unknown)", [], f"data={data.hex().upper()}"
        try:
            values = m.decode(data, decode_choices=True)
        except Exception as e:  # cantools raises DecodeError / ValueError subclasses by version
            return m.name, [], f"cannot decode ({e}) data={data.hex().upper()}"
        cells = [(s.name, values[s.name], s.unit or "") for s in m.signals if s.name in values]
        note = ""
        if can_id == self._brake_cmd and len(data) == 8 and crc8_j1850(data[:7]) != data[7]:
            note = "BAD CHECKSUM"
        return m.name, cells, note


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def _read(path: Path) -> Iterator[can.Message]:
    yield from can.LogReader(str(path))


def run(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if not path.is_file():
        print(f"haptics decode: no such file: {path}", file=sys.stderr)
        return 2
    try:
        decoder = Decoder(args.dbc, args.node_base)
    except (OSError, ValueError, cantools.database.UnsupportedDatabaseFormatError) as e:
        print(f"haptics decode: cannot load the DBC {args.dbc}: {e}", file=sys.stderr)
        return 2
    out = sys.stdout
    writer = csv.writer(out, lineterminator="\n") if args.csv else None
    if writer:
        writer.writerow(["timestamp", "channel", "id", "message", "signal", "value", "unit"])
    count = 0
    try:
        for msg in _read(path):
            count += 1
            name, cells, note = decoder.decode(msg)
            ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
            if writer:
                head = [f"{msg.timestamp:.6f}", msg.channel if msg.channel is not None else "", ident, name]
                for sig, value, unit in cells:  # str(float) is the shortest exact repr: no precision lost
                    writer.writerow([*head, sig, str(value), unit])
                if note or not cells:
                    writer.writerow([*head, "note", note, ""])
                continue
            parts = [f"{msg.timestamp:17.6f}", f"{ident:>8}", f"{name:<16}"]
            parts += [f"{f'{s}={_fmt(v)} {u}'.rstrip():<28}" for s, v, u in cells]
            if note:
                parts.append(note)
            out.write("  ".join(parts).rstrip() + "\n")
    except BrokenPipeError:  # `haptics decode x | head`
        return 0
    except Exception as e:  # LogReader raises format-specific errors for corrupt files
        print(f"haptics decode: cannot read {path} (after {count} frames): {type(e).__name__}: {e}",
              file=sys.stderr)
        return 1
    if count == 0:
        print(f"haptics decode: {path} holds no frames", file=sys.stderr)
    return 0
