"""``haptics conformance [bus options] [--emulate | --emulate-process] [--faults F.toml] [--rules LIST]
[--reboot-cmd CMD] [--json PATH]``: check a device on a bus against docs/protocol.md.

Without ``--emulate*`` it tests the device already on the bus (real time; a firmware under
development, or a finished device): heartbeats and their rate, the ENCODER counter, BRAKE_STATUS,
a command applied, rejection of stale and duplicate counters, a wrong CRC, a wrong DLC and an
out-of-range current, the watchdog's exact timing and its recovery, the command-conflict report,
and — with ``--reboot-cmd`` (a command that power-cycles the device) — its reboot behaviour. Each
rule is named, passes or fails with what was seen (tools/conformance/rules.py).

``--emulate`` tests our emulator instead (in this process, lockstep, on its own connection to the
bus), ``--emulate-process`` a ``haptics sim --lockstep`` child on the bus; ``--faults F.toml``
gives that emulator a non-conforming firmware (its ``[firmware]`` section: ``watchdog_samples``,
``heartbeat_every``, ``accept_stale``, ``ignore_crc``) to see the kit catch it. The tester's bus is
any python-can bus; IDs from ``--node-base``. Exit 0 when no rule failed, 1 when one did, 2 for bad
arguments or a bus that cannot be opened.
"""

from __future__ import annotations

import argparse
import json
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    from driver.bus.transport import add_bus_command

    p = add_bus_command(sub, "conformance", "check a device on a bus against the protocol (docs/protocol.md)",
                        __doc__)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--emulate", action="store_true", help="test our emulator (in this process, lockstep)")
    g.add_argument("--emulate-process", action="store_true",
                   help="test `haptics sim --lockstep` in a child process on this bus")
    p.add_argument("--faults", metavar="F.toml", help="the emulator's fault file (its [firmware] section)")
    p.add_argument("--watchdog", type=float, default=0.005, metavar="S",
                   help="the emulator's watchdog period (default 0.005, the protocol's)")
    p.add_argument("--rules", metavar="LIST", help="comma-separated rule ids (default: all)")
    p.add_argument("--reboot-cmd", metavar="CMD",
                   help="a command that power-cycles the device (the reboot rule)")
    p.add_argument("--timeout", type=float, default=30.0, metavar="S",
                   help="for the next ENCODER frame before the device counts as gone (default 30)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from driver.bus.transport import BusOpenError, bus_config, open_bus
    from firmware_sim.faults import FaultConfigError, load_faults
    from tools.cli.daemon import _bus_argv
    from tools.conformance.rules import IDS
    from tools.conformance.runner import check, summary

    err = sys.stderr
    only = None
    try:
        if args.rules:
            only = tuple(r.strip() for r in args.rules.split(",") if r.strip())
            bad = [r for r in only if r not in IDS]
            if bad:
                raise ValueError(f"--rules: unknown rule {bad[0]!r} (expected {', '.join(IDS)})")
        if args.faults:
            if not (args.emulate or args.emulate_process):
                raise ValueError("--faults: only for --emulate or --emulate-process (our emulator)")
            load_faults(args.faults)  # fail now, naming the key
        kind = "emulate" if args.emulate else "emulate-process" if args.emulate_process else "external"
        if kind == "emulate-process" and bus_config(args).get("interface") in ("virtual", "slcan", "serial"):
            raise ValueError("--emulate-process needs a bus another process can join (the hub, socketcan)")
    except (ValueError, FaultConfigError, BusOpenError) as e:
        print(f"haptics conformance: {e}", file=err)
        return 2
    node_base = args.node_base if args.node_base is not None else 0x100
    try:
        results, _ = check(lambda: open_bus(args), kind, node_base=node_base, faults=args.faults,
                           watchdog=args.watchdog, bus_args=_bus_argv(args), reboot_cmd=args.reboot_cmd,
                           only=only, timeout=args.timeout)
    except (BusOpenError, ValueError) as e:
        print(f"haptics conformance: {e}", file=err)
        return 2
    for r in results:
        print(r.line())
    print(f"haptics conformance: {summary(results)}")
    if args.json:
        from tools.atomic import write_text

        doc = {"node_base": node_base, "target": kind, "results": [r.__dict__ for r in results]}
        print(f"wrote {write_text(args.json, json.dumps(doc, indent=2) + chr(10))}")
    return 1 if any(r.status == "fail" for r in results) else 0
