"""The ``haptics`` command: one entry point, one module per subcommand.

Each subcommand module in ``SUBCOMMANDS`` exposes ``add_parser(subparsers)``, which registers its
parser with ``set_defaults(func=run)``; ``run(args) -> int`` is the exit status. Modules are
imported lazily per invocation, so a broken optional dependency only breaks its own subcommand.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand name -> module that implements it
SUBCOMMANDS = {
    "report": "tools.report.cli",
    "bench": "tools.bench",
    "hub": "driver.bus.hub",
    "log": "tools.buslog.log",
    "decode": "tools.buslog.decode",
    "sim": "firmware_sim.cli_sim",
    "daemon": "tools.cli.daemon",
    "demo": "tools.cli.demo",
    "known-edges": "tools.report.known_edges",
    "gains": "tools.report.gains",
    "device": "tools.device.cli",
    "replay": "tools.buslog.replay",
    "identify": "tools.identify.cli",
    "conformance": "tools.conformance.cli",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="haptics",
        description="Host driver, device emulator and sensorless force estimator for "
        "brake-actuated 3-DOF Delta haptic devices.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module in SUBCOMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name, help=f"see `haptics {name} --help`")
            continue
        importlib.import_module(module).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    only = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    parser = build_parser(only)
    args = parser.parse_args(argv)
    args.argv = list(argv)  # the command line as typed, for the provenance of generated tables
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
