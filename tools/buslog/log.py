"""``haptics log [bus options] OUT.{asc,blf,log,csv}``: record CAN traffic with python-can's Logger.

A ``can.Notifier`` thread feeds the writer, off any hot path. SIGINT or SIGTERM ends the recording
cleanly: the frames already on their way are drained (until the bus is quiet for ``--drain`` s), the
notifier is stopped, the writer flushed and closed, and the number of frames written is printed, so the
file holds every frame the logger received. ``--rotate-size BYTES`` rotates with python-can's
``SizedRotatingLogger`` (older parts are renamed ``OUT_<time>_#NNN.<ext>`` next to OUT).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

import can

from driver.bus.transport import BusOpenError, add_bus_args, open_bus

FORMATS = (".asc", ".blf", ".log", ".csv")
ROTATING_FORMATS = (".asc", ".blf", ".log", ".csv", ".txt")


class Counter(can.Listener):
    """Counts frames (runs in the notifier thread, after the writer)."""

    def __init__(self) -> None:
        self.count = 0
        self.last_rx = time.monotonic()

    def on_message_received(self, msg: can.Message) -> None:
        self.count += 1
        self.last_rx = time.monotonic()


def add_parser(sub) -> None:
    p = sub.add_parser("log", help="record CAN traffic to .asc/.blf/.log/.csv (python-can Logger)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", metavar="OUT",
                   help="output file; the suffix picks the format: " + " ".join(FORMATS))
    p.add_argument("--rotate-size", type=int, default=0, metavar="BYTES",
                   help="start a new file when the current one reaches BYTES (SizedRotatingLogger)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--drain", type=float, default=0.1, metavar="S",
                   help="on stop, keep recording until no frame arrived for S seconds (max 2 s; default 0.1)")
    add_bus_args(p)
    p.set_defaults(func=run)


def _writer(out: Path, rotate_size: int) -> can.Listener:
    suffix = out.suffix.lower()
    if suffix == ".db":
        raise ValueError(".db is refused: python-can's SqliteWriter drops queued frames when it stops; "
                         "use .blf, .log or .csv")
    allowed = ROTATING_FORMATS if rotate_size else FORMATS
    if suffix not in allowed:
        raise ValueError(f"unsupported log format {suffix or '(no suffix)'!r}; "
                         f"use one of {', '.join(allowed)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    if rotate_size:
        if rotate_size < 1024:
            raise ValueError(f"--rotate-size {rotate_size} is too small (at least 1024 bytes)")
        return can.SizedRotatingLogger(str(out), max_bytes=rotate_size)
    return can.Logger(str(out))


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    try:
        writer = _writer(out, args.rotate_size)
    except (ValueError, OSError) as e:
        print(f"haptics log: {e}", file=sys.stderr)
        return 2
    try:
        bus = open_bus(args)
    except BusOpenError as e:
        writer.stop()
        print(f"haptics log: {e}", file=sys.stderr)
        return 1

    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    counter = Counter()
    notifier = can.Notifier(bus, [writer, counter], timeout=0.05)
    print(f"haptics log: recording {bus.channel_info} to {out} (Ctrl-C to stop)", file=sys.stderr, flush=True)
    try:
        stop.wait(args.duration)
        # frames already sent may still be in the socket: keep recording until the bus is quiet
        deadline = time.monotonic() + 2.0
        while time.monotonic() - counter.last_rx < args.drain and time.monotonic() < deadline:
            time.sleep(args.drain / 4)
    finally:
        notifier.stop(timeout=5.0)  # joins the reader thread, then stop()s the writer: flush + close
        bus.shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    error = getattr(notifier, "exception", None)
    print(f"haptics log: {counter.count} frames written to {out}", flush=True)
    if error is not None:
        print(f"haptics log: the writer failed: {error}", file=sys.stderr)
        return 1
    return 0

