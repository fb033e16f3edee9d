"""``haptics sim``: run the device emulator on any python-can bus, or as an slcan adapter on a pty.

Examples::

    haptics hub &                                   # one terminal: the bus
    haptics sim --scenario 2 --truth                # defaults to the hub (see driver/bus/transport.py)
    haptics sim --interface virtual --channel x     # in-process only (useless from a shell)
    haptics sim --slcan --lockstep                  # prints the pty; the host opens it with
                                                    #   --interface slcan --channel /dev/pts/N
    haptics sim --faults faults.toml --duration 10  # fault injection (firmware_sim/faults.py)
    haptics sim --device my_device.toml             # your device's parameters as the truth

SIGUSR1 power-cycles both nodes at the next sample (a reboot, e.g. for ``haptics conformance``).
Prints a one-line status every ``--status-every`` seconds and exits cleanly on SIGINT/SIGTERM
(exit 0), or with 1 if the device faulted (plant left the workspace) or the loop crashed, 2 for bad
arguments or a bus that cannot be opened.
"""

from __future__ import annotations

import argparse
import gc
import signal
import sys
import threading
import time

from driver.bus.rt import set_timer_slack
from estimator.device_file import Device, DeviceFileError, load_device
from estimator.scenario import ScenarioError, load_scenario_file

from .clock import RealTimeClock
from .emulator import Emulator, resolve_scenario
from .encoder_node import staggered_offsets
from .faults import FaultConfigError, load_faults

_WD = {0: "OK", 1: "EXPIRED", 2: "WAITING"}
_STATE = {0: "BOOT", 1: "OPERATIONAL", 2: "FAULT"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    from driver.bus.placement import add_placement_arg
    from driver.bus.transport import add_bus_command  # the shell around the emulator; the nodes never see it

    p = add_bus_command(sub, "sim", "run the device emulator on a CAN bus (or as an slcan pty)", __doc__)
    p.add_argument("--slcan", action="store_true",
                   help="present the device as an slcan (Lawicel) adapter on a pty instead of joining a bus")
    p.add_argument("--slcan-link", metavar="PATH", help="with --slcan: also make a symlink PATH to the pty")
    p.add_argument("--lockstep", action="store_true",
                   help="advance one sample per host BRAKE_CMD (or after --lockstep-timeout), "
                   "not in real time")
    p.add_argument("--lockstep-timeout", type=float, default=0.1, metavar="S",
                   help="lockstep: advance anyway after S seconds without a command (default 0.1)")
    p.add_argument("--lead", type=float, default=None, metavar="S",
                   help="real time: compute each sample S s before its deadline, send it AT the deadline "
                   "(default 0.0004, at most 0.4 periods; later commands count for the next sample)")
    p.add_argument("--spin", type=float, default=None, metavar="S",
                   help="real time: poll the bus without blocking for the last S s before computing "
                   "(default: the placement's, 0.6 ms shared, 0.55 ms apart, 0 off); a blocked process "
                   "wakes up to ~0.4 ms late on a VM")
    add_placement_arg(p, "sim")
    p.add_argument("--scenario", default="1", metavar="ID", help="scenario id (default 1)")
    p.add_argument("--scenario-file", metavar="FILE.toml",
                   help="take the scenario from this file instead of the paper's scenarios")
    p.add_argument("--truth", action="store_true", help="send the TRUTH debug frame (true user force)")
    p.add_argument("--device", metavar="FILE.toml",
                   help="the emulated device's parameters (a device file; default: the paper's device); "
                   "a scenario's plant = {...} applies on top of it. Its node base and encoder resolution "
                   "are the defaults of --node-base and --encoder-bits")
    p.add_argument("--faults", metavar="FILE.toml",
                   help="fault injection config (see firmware_sim/faults.py)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of device time")
    p.add_argument("--watchdog", type=float, default=0.005, metavar="S",
                   help="brake command watchdog period (default 0.005)")
    p.add_argument("--encoder-bits", type=int, metavar="N", help="encoder resolution, bits/rev (default 14)")
    p.add_argument("--stagger", action="store_true",
                   help="offset the three encoders' count grids by 0, 1/3, 2/3 LSB")
    p.add_argument("--status-every", type=float, default=2.0, metavar="S",
                   help="seconds between status lines (default 2; 0: none)")
    p.set_defaults(func=run)


def _scenario(args: argparse.Namespace):
    if args.scenario_file:
        table = {str(s.id): s for s in load_scenario_file(args.scenario_file)}
        if str(args.scenario) not in table:
            raise ScenarioError(f"{args.scenario_file}: no scenario {args.scenario!r} "
                                f"(has {', '.join(table)})")
        return table[str(args.scenario)]
    return resolve_scenario(args.scenario)


def _status(emu: Emulator, wall: float) -> str:
    b = emu.brake
    st = emu.clock.stats
    rej = sum(b.rejected.values())
    text = (f"t={emu.t:8.3f} s  k={emu.k}  {emu.k / max(wall, 1e-9):6.0f} samples/s  "
            f"tx={emu.tx_frames} rx={emu.rx_frames}  cmd ok={b.accepted} rejected={rej} "
            f"ignored={b.ignored}  watchdog={_WD.get(b.watchdog, b.watchdog)} trips={b.trips}  "
            f"brake={_STATE.get(b.state, b.state)}")
    if emu.realtime:
        text += (f"  late>0.1ms={st.late_over_100us} late>0.5ms={st.late_over_500us} "
                 f"max={st.max_late_s * 1e3:.1f}ms")
    else:
        text += f"  timeouts={st.timeouts}"
    if emu.error is not None:
        text += "  DEVICE FAULT"
    return text


def _place(args: argparse.Namespace) -> str:
    """Pin this process (the emulator thread inherits it) as the placement says and set its --spin;
    returns the status line. A lockstep or slcan device takes no placement (it blocks on the host)."""
    from driver.bus import placement

    kind = args.placement or placement.default_kind()
    if args.lockstep or args.slcan:
        kind = "off"
    try:
        p = placement.choose(kind)
    except ValueError as err:
        print(f"haptics sim: --placement {kind}: {err}; running unplaced", file=sys.stderr)
        p = placement.choose("off")
    if args.spin is None:
        args.spin = p.sim_spin
    line = p.describe("sim") if p.kind != "off" else (
        "placement off: the emulator blocks on the host's commands" if args.lockstep else p.describe("sim"))
    for w in placement.apply_to_process(p.companion_cpus(), p.sim_priority):
        line += f"; warning: {w}"
    return line


def run(args: argparse.Namespace) -> int:
    from driver.bus.transport import BusOpenError, node_ids, open_bus

    try:
        scn = _scenario(args)
        faults = load_faults(args.faults) if args.faults else None
        device = load_device(args.device) if args.device else Device()
    except (ScenarioError, FaultConfigError, DeviceFileError, ValueError) as err:
        print(f"haptics sim: {err}", file=sys.stderr)
        return 2
    if args.node_base is None:
        args.node_base = device.node_base
    params = device.params if scn.gravity else device.params.without_gravity()
    bits = args.encoder_bits if args.encoder_bits is not None else params.encoder_bits
    offsets = staggered_offsets(bits or 14) if args.stagger else (0.0, 0.0, 0.0)
    try:
        if args.slcan:
            from .slcan_pty import SlcanPtyBus

            bus = SlcanPtyBus(link=args.slcan_link)
        else:
            bus = open_bus(args, attach=True)  # a hub it starts runs in the emulator's own thread
    except (BusOpenError, OSError) as err:
        print(f"haptics sim: {err}", file=sys.stderr)
        return 2
    placed = _place(args)
    try:
        clock = "lockstep" if args.lockstep else RealTimeClock(scn.dt, lead=args.lead, spin=args.spin)
        emu = Emulator(bus, scn, params=params, ids=node_ids(args), clock=clock,
                       lockstep_timeout=args.lockstep_timeout, truth_frames=args.truth, faults=faults,
                       watchdog=args.watchdog, encoder_bits=bits, encoder_offsets=offsets,
                       record=int(60 / scn.dt))  # keep the last minute of truth, not hours of it
    except ValueError as err:
        bus.shutdown()
        print(f"haptics sim: {err}", file=sys.stderr)
        return 2
    where = f"slcan adapter on {bus.path}" if args.slcan else getattr(bus, "channel_info", str(bus))
    print(f"haptics sim: scenario {scn.id!r} ({scn.name}), {emu.clock.name} clock, node base "
          f"0x{emu.ids.base:03X}, {where}", flush=True)
    if args.slcan:
        print(f"haptics sim: connect with --interface slcan --channel {bus.path}", flush=True)
    print(f"haptics sim: {placed}", flush=True)

    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    old[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, lambda signum, frame: emu.request_reboot("both"))
    set_timer_slack(1)  # sleeps overshoot by ~50 µs otherwise (docs/realtime.md); silent if refused
    gc.collect()
    gc.freeze()  # the setup heap is never scanned again
    # and no automatic collection: one triggered by an allocation in the send (can.Message, the
    # hub's frame text) delayed every 10th ENCODER frame by 0.1-0.3 ms in some runs (gen-1 every
    # 10 gen-0). The emulator collects gen 0 itself right after each sample's frames have gone out
    gc.disable()
    wall0 = time.monotonic()
    emu.start(args.duration)
    next_status = wall0 + args.status_every
    try:
        while emu.running and not stop.is_set():
            timeout = 0.2
            if args.status_every > 0:
                timeout = max(0.0, min(timeout, next_status - time.monotonic()))
            stop.wait(timeout)
            if args.status_every > 0 and time.monotonic() >= next_status:
                print(_status(emu, time.monotonic() - wall0), flush=True)
                next_status += args.status_every
    finally:
        emu.stop()
        for s, h in old.items():
            signal.signal(s, h)
        bus.shutdown()
    print("done: " + _status(emu, time.monotonic() - wall0), flush=True)
    if emu.error is not None:
        print(f"haptics sim: DEVICE FAULT: {emu.error}", file=sys.stderr)
        return 1
    if emu.thread_error is not None:
        print(f"haptics sim: emulator crashed: {emu.thread_error!r}", file=sys.stderr)
        return 1
    return 0
