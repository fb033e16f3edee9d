"""``haptics device show [--device FILE] [--scenario-file F --scenario ID] [--out PATH]``,
``haptics device check FILE``: device files (estimator/device_file.py, docs/devices.md).

``show`` prints the defaults (the paper's device) as a commented device file to start from, or the
given device file with every key filled in. With ``--scenario-file``/``--scenario`` it prints the
truth that scenario's ``plant = { ... }`` makes of that device: the emulated device of a mismatch
run, as a device file (e.g. to run the host on the matched model). ``check`` validates a file and
prints its lumped model values. A bad key or value stops with one line naming it (exit 2).
"""

from __future__ import annotations

import argparse
import sys

from estimator.device_file import Device, DeviceFileError, load_device, plant_params, to_toml
from estimator.scenario import ScenarioError, load_scenario_file

HEADER = """passive-haptics device file (docs/devices.md). Units: SI, angles in degrees.
Every key is optional; a missing key keeps the paper's value. Use it with --device FILE.toml
on haptics daemon, sim, report, demo, replay and identify."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("device", help="device files: print the defaults or a file, check a file",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    acts = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = acts.add_parser("show", help="print a device file (default: the paper's device)")
    show.add_argument("--device", metavar="FILE.toml", help="the device file to print in full")
    show.add_argument("--scenario-file", metavar="FILE.toml", help="print the truth of a scenario's plant")
    show.add_argument("--scenario", metavar="ID", help="the scenario's id in --scenario-file")
    show.add_argument("--out", metavar="PATH",
                      help="write it to PATH (whole or not at all) instead of stdout")
    check = acts.add_parser("check", help="validate a device file and print its lumped model values")
    check.add_argument("file", metavar="FILE.toml")
    p.set_defaults(func=run)


def _plant_of(device: Device, path: str, sid: str | None) -> Device:
    table = {str(s.id): s for s in load_scenario_file(path)}
    if sid is None or str(sid) not in table:
        raise ScenarioError(f"--scenario: expected one of the ids in {path} ({', '.join(table)}), "
                            f"got {sid!r}")
    scn = table[str(sid)]
    return Device(plant_params(device.params, scn.plant, f"scenario {scn.id!r}"), device.node_base,
                  f"{path}#{sid}")


def run(args: argparse.Namespace) -> int:
    try:
        if args.action == "check":
            d = load_device(args.file)
            p = d.params
            print(f"{args.file}: ok; lumped model I_a = {p.I_a:.6g} kg·m², m = {p.m:.6g} kg, arm moment "
                  f"{p.arm_gravity_moment:.6g} kg·m, c_d = {p.c_d:.6g} N·m·s/rad, brake "
                  f"{p.brake_max_torque / p.brake_max_current:.6g} N·m/A up to {p.brake_max_current:g} A, "
                  f"{p.encoder_bits}-bit encoders, node base 0x{d.node_base:03X}")
            return 0
        d = load_device(args.device) if args.device else Device()
        header = HEADER
        if args.scenario_file:
            d = _plant_of(d, args.scenario_file, args.scenario)
            header += f"\nThe truth of scenario {args.scenario!r} in {args.scenario_file}."
        elif args.scenario is not None:
            raise ScenarioError("--scenario needs --scenario-file")
        elif args.device:
            header += f"\nFrom {args.device}."
        text = to_toml(d, header)
    except (DeviceFileError, ScenarioError) as err:
        print(f"haptics device: {err}", file=sys.stderr)
        return 2
    if args.out:
        from tools.atomic import write_text

        print(f"wrote {write_text(args.out, text)}")
    else:
        sys.stdout.write(text)
    return 0
