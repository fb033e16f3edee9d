"""``haptics daemon``: the 1 kHz control loop on a CAN bus (driver/daemon.py).

Examples::

    haptics hub &                                        # the bus
    haptics sim --scenario 3 --truth &                   # a device (or real hardware)
    haptics daemon --config driver/example_daemon.toml --telemetry run.npz --log-can run.blf

One ControlStep per encoder frame; a status line every ``loop.status_every`` seconds and the full
timing table at exit. Apps drive the device through the app endpoint (docs/app.md), on by default:
``ws://127.0.0.1:29537/ws`` and the live dashboard at ``http://127.0.0.1:29537/`` (``--app-port 0``:
off; ``--app-host`` other than a loopback address needs ``--app-token``).
``--log-can`` records the bus with ``haptics log`` in a child process (in
this process only for ``virtual``), so log writing never competes with the loop for the GIL.
SIGINT/SIGTERM: brakes to zero, telemetry and CAN log flushed, exit 0.
Exit 2 for a bad config (one line naming the key) or a bus that cannot be opened, 1 if the device
does not answer (the message names the missing node) or the loop failed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import can

_NO_SECOND_CONNECTION = ("slcan", "serial")


class CanRecorder:
    """``--log-can`` in-process (the ``virtual`` bus, which only this process can see): python-can's
    Logger fed by a Notifier on a second connection to the bus.

    A second connection sees the bus as any other node does: the device's frames and the daemon's
    own commands, in bus order. The writer is ``haptics log``'s (tools/buslog/log.py). On stop it keeps
    recording until the bus has been quiet for ``drain`` s (max 2 s), so the final zero-current
    commands are in the file, then flushes and closes it.
    """

    def __init__(self, bus: can.BusABC, path: str | Path, drain: float = 0.1) -> None:
        from tools.buslog.log import Counter, _writer

        self.bus = bus
        self.path = Path(path)
        self.writer = _writer(self.path, 0)
        self.counter = Counter()
        self.drain = drain
        self.notifier: can.Notifier | None = None

    def start(self) -> None:
        self.notifier = can.Notifier(self.bus, [self.writer, self.counter], timeout=0.05)

    def stop(self) -> None:
        try:
            if self.notifier is not None:
                deadline = time.monotonic() + 2.0
                while time.monotonic() - self.counter.last_rx < self.drain and time.monotonic() < deadline:
                    time.sleep(self.drain / 4)
                self.notifier.stop(timeout=5.0)  # joins the reader, stops (flushes, closes) the writer
            else:
                self.writer.stop()
        finally:
            self.bus.shutdown()


class LogProcess:
    """``--log-can`` on a bus other processes can join: ``haptics log`` in a child process.

    Writing a log is CPU work in Python for every frame (~3 frames/ms here); in the daemon's
    process it would compete with the loop for the GIL (measured: compute p99 up to 2.5× worse),
    so it runs beside it. The child gets the same bus options; stop() sends
    it SIGTERM, and it drains, flushes and closes the file as ``haptics log`` always does.
    """

    def __init__(self, bus_args: list[str], path: str | Path, timeout: float = 30.0) -> None:
        self.cmd = [sys.executable, "-m", "tools.cli", "log", str(path), *bus_args]
        self.path = Path(path)
        self.timeout = timeout
        self.proc: subprocess.Popen | None = None
        self.output = ""
        self.count: int | None = None

    def start(self) -> None:
        if self.proc is not None:  # started already (before the daemon joined the bus)
            return
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        from driver.bus.rt import die_with_parent

        me = os.getpid()  # a daemon killed outright must not leave its recorder running for ever
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, env=env,
                                     preexec_fn=lambda: die_with_parent(me))
        assert self.proc.stdout is not None
        first = self.proc.stdout.readline()  # "recording ..." once its bus is open
        if "recording" not in first:
            rest = self.proc.communicate(timeout=self.timeout)[0]
            raise RuntimeError(f"--log-can: the recorder did not start: {first}{rest}".strip())
        time.sleep(0.25)  # the hub holds a joining client's frames for 0.2 s: let them start flowing

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.output = self.proc.communicate(timeout=self.timeout)[0] or ""
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.output = self.proc.communicate()[0] or ""
        m = re.search(r"(\d+) frames written", self.output)
        self.count = int(m.group(1)) if m else None
        if self.proc.returncode != 0:
            raise RuntimeError(f"--log-can: the recorder failed (exit {self.proc.returncode}): "
                               f"{self.output.strip()}")


def _bus_argv(args: argparse.Namespace) -> list[str]:
    """The bus options of this command line, for a child process."""
    out = []
    for key in ("interface", "channel", "bitrate", "host", "port"):
        v = getattr(args, key, None)
        if v is not None:
            out += [f"--{key}", str(v)]
    return out


def add_parser(sub: argparse._SubParsersAction) -> None:
    from driver.bus.placement import add_placement_arg
    from driver.bus.transport import add_bus_command

    p = add_bus_command(sub, "daemon", "run the 1 kHz control loop (Kalman velocity, observer, controller)",
                        __doc__)
    p.add_argument("--config", metavar="FILE.toml",
                   help="daemon configuration (see driver/example_daemon.toml; default: all defaults)")
    p.add_argument("--device", metavar="FILE.toml",
                   help="the device file: the host's model, encoder offsets, node base and resolution "
                   "(docs/devices.md; replaces the config's device.file; default: the paper's device)")
    p.add_argument("--telemetry", metavar="PATH",
                   help="write telemetry to PATH (.npz or .csv); without it only the newest "
                        "[telemetry] keep rows (default 60000, 60 s at 1 kHz) are held in memory")
    p.add_argument("--log-can", metavar="FILE", help="record the bus traffic (.asc, .blf, .log, .csv)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--cycles", type=int, metavar="N", help="stop after N control cycles")
    p.add_argument("--rt-priority", type=int, metavar="P",
                   help="run the loop at SCHED_FIFO priority P (falls back with a warning)")
    p.add_argument("--cpu", type=int, metavar="N", help="pin the loop to CPU N (falls back with a warning)")
    add_placement_arg(p, "daemon")
    p.add_argument("--status-every", type=float, metavar="S", help="seconds between status lines (0: none)")
    p.add_argument("--stats-json", metavar="PATH", help="write the exit statistics as JSON")
    p.add_argument("--quiet", action="store_true", help="no status lines (the exit table is still printed)")
    p.add_argument("--app-port", type=int, default=29537, metavar="P",
                   help="the app endpoint's port: WebSocket at /ws, dashboard at / (default 29537; 0: off)")
    p.add_argument("--app-host", default="127.0.0.1", metavar="H",
                   help="address the app endpoint listens on (default 127.0.0.1; another than a loopback "
                        "address needs --app-token)")
    p.add_argument("--app-token", metavar="T", help="every app connection must present T (?token=T or "
                   "Authorization: Bearer T)")
    p.set_defaults(func=run)


def _placed(cfg, args: argparse.Namespace) -> tuple[dict, str]:
    """The loop settings the placement chooses (docs: driver/bus/placement.py), except where the
    config file or the command line set them; and the status line that says so."""
    from driver.bus import placement

    kind = args.placement or placement.default_kind()
    prio = args.rt_priority if args.rt_priority is not None else (
        cfg.rt_priority if "loop.rt_priority" in cfg.given else None)
    try:
        p = placement.choose(kind, priority=prio or None)
    except ValueError as err:
        from driver.config import ConfigError

        raise ConfigError(f"--placement {kind}: {err}") from None
    over: dict = {}
    if p.kind != "off":
        for key, value in (("rt_priority", p.rt_priority), ("cpu", p.loop_cpu), ("spin", p.spin)):
            if f"loop.{key}" not in cfg.given:  # the command line's --cpu/--rt-priority win below
                over[key] = value
    line = p.describe("daemon")
    kept = sorted(k for k in ("loop.rt_priority", "loop.cpu", "loop.spin") if k in cfg.given)
    if kept and p.kind != "off":
        line += f"; kept from {cfg.source}: {', '.join(kept)}"
    return over, line


def _config(args: argparse.Namespace):
    from driver.config import load_config, parse_config

    device = getattr(args, "device", None)
    cfg = load_config(args.config, device) if args.config else parse_config({}, "<defaults>", device)
    over, args.placement_line = _placed(cfg, args)
    if args.rt_priority is not None:
        over["rt_priority"] = args.rt_priority
    if args.cpu is not None:
        over["cpu"] = args.cpu
    if args.status_every is not None:
        over["status_every"] = args.status_every
    if args.node_base is not None:
        over["node_base"] = args.node_base
    return replace(cfg, **over) if over else cfg


def run(args: argparse.Namespace) -> int:
    from driver.app.bridge import AppBridge, AppConfigError
    from driver.app.http import is_loopback
    from driver.app.shared import AppPort
    from driver.bus.transport import BusOpenError, bus_config, open_bus
    from driver.client import CommandConflictError, FirmwareError, NodeMissingError
    from driver.config import ConfigError
    from driver.daemon import Daemon

    err = sys.stderr
    try:
        cfg = _config(args)
        if args.rt_priority is not None and not 0 <= args.rt_priority <= 99:
            raise ConfigError(f"--rt-priority: expected 1..99 (0: off), got {args.rt_priority}")
        if args.telemetry and Path(args.telemetry).suffix.lower() not in (".npz", ".csv"):
            raise ConfigError("--telemetry: expected a file name ending in .npz or .csv, "
                              f"got {args.telemetry!r}")
        if not 0 <= args.app_port <= 65535:
            raise ConfigError(f"--app-port: expected 1..65535 (0: off), got {args.app_port}")
        if args.app_port and not is_loopback(args.app_host) and not args.app_token:
            raise ConfigError(f"--app-host {args.app_host}: not a loopback address; anyone who can reach it "
                              "could drive the device: give --app-token T as well")
    except ConfigError as e:
        print(f"haptics daemon: {e}", file=err)
        return 2
    recorders: list = []
    bus = None
    port = None
    try:
        # the recorder joins the bus before the daemon does: every frame the daemon can receive is in
        # the log (haptics replay reproduces the daemon from it), not only those after the recorder's
        # slower start-up
        if args.log_can:
            from tools.buslog.log import _writer

            _writer(Path(args.log_can), 0).stop()  # a bad suffix fails here, with canlog's message
            iface = bus_config(args).get("interface")
            if iface in _NO_SECOND_CONNECTION:
                raise BusOpenError("--log-can needs a bus a second program can join (the hub, socketcan); "
                                   "this interface is point to point")
            if iface == "virtual":  # in-process only: the recorder must live in this process
                recorders.append(CanRecorder(open_bus(args), args.log_can))
            else:
                rec = LogProcess(_bus_argv(args), args.log_can)
                recorders.append(rec)
                rec.start()
        bus = open_bus(args)
        status = None if args.quiet else (lambda line: print(line, flush=True))
        port = AppPort(cfg.telemetry_capacity) if args.app_port else None
        daemon = Daemon(bus, cfg, telemetry=args.telemetry, recorders=recorders, status=status, owns_bus=True,
                        app=port)
        loop_cpu = daemon.cfg.cpu  # the endpoint process off the loop's CPU (the placement's)
        app_cpus = (set(os.sched_getaffinity(0)) - {loop_cpu}) or None \
            if loop_cpu is not None and hasattr(os, "sched_getaffinity") else None
        app = AppBridge(daemon, args.app_host, args.app_port, args.app_token,
                        cpus=app_cpus).start() if port else None
    except (BusOpenError, ConfigError, ValueError, OSError, RuntimeError) as e:  # AppConfigError: ValueError
        if isinstance(e, AppConfigError):
            e = AppConfigError(f"{e} (--app-port 0 turns the endpoint off)")
        if port is not None:
            port.close()
        for r in recorders:
            try:
                r.stop()
            except Exception:  # noqa: BLE001 — the error to report is the first one
                pass
        if bus is not None:
            bus.shutdown()
        print(f"haptics daemon: {e}", file=err)
        return 2

    def on_signal(signum, frame) -> None:
        daemon.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    where = getattr(bus, "channel_info", str(bus))
    scene = cfg.scene["type"]
    if scene == "profile":
        scene += f" (scenario {cfg.scene['scenario']})"
    dev = f", device {cfg.device.source}" if cfg.device is not None else ""
    print(f"haptics daemon: {where}, node base 0x{cfg.node_base:03X}{dev}, observer {cfg.observer} "
          f"(gain {cfg.gain():g}), velocity {cfg.velocity_filter}, scene {scene}", flush=True)
    print(f"haptics daemon: {args.placement_line}", flush=True)
    if app is not None:
        print(f"haptics daemon: apps at {app.url}, dashboard at http://{app.host}:{app.port}/", flush=True)
    code = 0
    try:
        daemon.run(n_cycles=args.cycles, duration=args.duration)
    except (NodeMissingError, FirmwareError, CommandConflictError) as e:
        print(f"haptics daemon: {e}", file=err)
        code = 1
    except Exception as e:  # the loop crashed: the brakes were zeroed by run()'s shutdown
        print(f"haptics daemon: loop failed: {type(e).__name__}: {e}", file=err)
        code = 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if app is not None:
            app.stop()
        if port is not None:
            port.close()
    if daemon.client.silent:  # refused: another host has the device, this daemon never commanded it
        return code
    print("haptics daemon: stopped; brakes at zero current", flush=True)
    print(daemon.table(), flush=True)
    if args.telemetry:
        print(f"haptics daemon: telemetry {daemon.writer.rows_written} rows -> {args.telemetry}", flush=True)
    if args.log_can and recorders:
        r = recorders[0]
        n = r.counter.count if isinstance(r, CanRecorder) else r.count
        print(f"haptics daemon: CAN log {n} frames -> {args.log_can}", flush=True)
    if args.stats_json:
        from tools.atomic import write_text

        write_text(args.stats_json, json.dumps(daemon.summary, indent=2, default=str) + "\n")
    if daemon.writer.error is not None:
        print(f"haptics daemon: telemetry writer failed: {daemon.writer.error!r}", file=err)
        code = code or 1
    return code
