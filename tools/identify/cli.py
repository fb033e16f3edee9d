"""``haptics identify LOG --out device.toml [--device FILE] [--config FILE] [--gravity on|off]
[--cutoff HZ] [--json PATH]``: a device's dynamic parameters from a recorded bus log.

The log must hold a force reference: the TRUTH frames (the emulator's ``--truth``; on a real device,
a handle force sensor's frames in their place, used once, at calibration) while the handle is
moved by hand in all directions at several speeds, brakes released (samples with a brake current
are left out). The log is decoded as the daemon decodes it live (tools/buslog/logread.py); the fit
is linear least squares on the lumped model's linear-in-parameters form (tools/identify/regress.py):
I_a and m as they enter M, the joint damping c_d, and with gravity on the arm's gravity moment.

Only those lumped values can be identified: the model sees the bodies I_m, m_a, m_b, m_c only
through them. The device file written is the prior one (``--device``, else the paper's) with the
identified values as its ``[inertia] I_a``, ``m`` (and ``arm_moment``) and ``[damping] c_d``, which
replace what the bodies would give (estimator/device_file.py's lumped convention); each value's
standard errors and the fit's residual are in its header and printed. Written whole or not at all.
Exit 2 for a bad argument, config or device file, 1 for a log or data that cannot identify them.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
from dataclasses import replace
from pathlib import Path

from estimator.params import DeviceParams
from tools.identify.regress import UNITS, Fit, IdentifyError, identified_params, identify


def add_parser(sub: argparse._SubParsersAction) -> None:
    from driver.bus.transport import parse_int

    p = sub.add_parser("identify", help="identify a device's masses, inertia and damping from a bus log",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG", help="a CAN log with TRUTH (force reference) frames")
    p.add_argument("--out", metavar="FILE.toml", required=True, help="the device file to write")
    p.add_argument("--device", metavar="FILE.toml", help="the prior device file (geometry, brakes, encoders)")
    p.add_argument("--config", metavar="FILE.toml", help="the daemon configuration the log was recorded with")
    p.add_argument("--node-base", type=parse_int, metavar="ID", help="the recorded device's node base")
    p.add_argument("--gravity", choices=("on", "off"),
                   help="did gravity act on the device (a real one: on)? default: the config's (off)")
    p.add_argument("--cutoff", type=float, default=15.0, metavar="HZ",
                   help="the fit's low-pass [Hz], above the motion's band (default 15)")
    p.add_argument("--json", metavar="PATH", help="write the fit (values, standard errors, residual) as JSON")
    p.set_defaults(func=run)


def header(log: str, fit: Fit, prior_source: str, gravity: bool, argv: list[str] | None) -> str:
    from tools.markdown import commit

    when = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    cmd = " ".join(argv or ["identify", log])
    lines = [f"passive-haptics device file, identified by `haptics {cmd}`",
             f"{when}, commit {commit()}, from {log} (prior: {prior_source}), "
             f"gravity {'on' if gravity else 'off'}.",
             f"{fit.samples} samples, low-pass {fit.cutoff:g} Hz; relative residual "
             f"{fit.relative_residual:.3g} (RMS {fit.residual_rms:.3g} N·m), "
             f"condition number {fit.condition:.3g}.",
             "Only the lumped values can be identified: I_a, m (and arm_moment) below replace what the",
             "bodies I_m, m_a, m_b, m_c would give, which are the prior's, for reference (docs/devices.md).",
             "value ± standard error (σ²(AᵀA)⁻¹) / Newey–West standard error:"]
    for i, n in enumerate(fit.names):
        lines.append(f"  {n} = {fit.value[i]:.6g} ± {fit.se[i]:.2g} / {fit.se_hac[i]:.2g} {UNITS[n]}")
    return "\n".join(lines)


def format_fit(fit: Fit, prior: DeviceParams) -> str:
    pv = {"I_a": prior.I_a, "m": prior.m, "c_d": prior.c_d, "arm_moment": prior.arm_gravity_moment}
    lines = [f"{'parameter':<11} {'prior':>11} {'identified':>11} {'change':>8} {'std err':>9} "
             f"{'(Newey–West)':>12}  unit", "-" * 76]
    for i, n in enumerate(fit.names):
        v = fit.value[i]
        lines.append(f"{n:<11} {pv[n]:11.5g} {v:11.5g} {100 * (v / pv[n] - 1):+7.2f}% "
                     f"{100 * fit.se[i] / abs(v):8.3f}% {100 * fit.se_hac[i] / abs(v):11.3f}%  {UNITS[n]}")
    lines.append(f"{fit.samples} samples; relative residual {fit.relative_residual:.4f}, RMS "
                 f"{fit.residual_rms:.3g} N·m; condition number {fit.condition:.3g}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from driver.config import ConfigError, load_config, parse_config
    from driver.protocol import NodeIds
    from estimator.device_file import Device, DeviceFileError, to_toml
    from estimator.params import PAPER
    from tools.atomic import write_text
    from tools.buslog.logread import LogError, host_view, read_frames

    err = sys.stderr
    try:
        if args.config:
            cfg = load_config(args.config, args.device)
        else:
            cfg = parse_config({}, "<defaults>", args.device)
        if args.node_base is not None:
            cfg = replace(cfg, node_base=args.node_base)
        if Path(args.out).suffix.lower() != ".toml":
            raise ConfigError(f"--out: expected a device file name ending in .toml, got {args.out!r}")
    except ConfigError as e:
        print(f"haptics identify: {e}", file=err)
        return 2
    prior = cfg.device.params if cfg.device is not None else PAPER
    prior = replace(prior, encoder_bits=cfg.encoder_bits)
    gravity = args.gravity == "on" if args.gravity else any(cfg.params().gravity)
    model = prior if gravity else prior.without_gravity()
    if gravity and not any(prior.gravity):
        print("haptics identify: --gravity on, but the device file's gravity vector is zero", file=err)
        return 2
    try:
        view = host_view(read_frames(args.log), NodeIds(cfg.node_base), encoder_bits=cfg.encoder_bits,
                         offsets=prior.encoder_offsets, dt=cfg.dt, stale_limit=cfg.stale_limit,
                         firmware=cfg.firmware, source=args.log)
        fit = identify(view.k, view.theta, view.F_true, view.command, model, cfg.dt, gravity=gravity,
                       cutoff=args.cutoff)
        bad = [n for n, v in zip(fit.names, fit.value, strict=True)
               if not (v > 0 or (n == "c_d" and v >= 0))]
        if bad:
            raise IdentifyError(f"the fit gives {bad[0]} = {fit.value[fit.names.index(bad[0])]:.3g}, not a "
                                "physical value: the motion does not determine it")
        new = Device(identified_params(prior, fit), cfg.node_base)
        src = cfg.device.source if cfg.device is not None else "the paper's device"
        text = to_toml(new, header(args.log, fit, src, gravity, getattr(args, "argv", None)))
    except (LogError, IdentifyError, DeviceFileError) as e:
        print(f"haptics identify: {e}", file=err)
        return 1
    c = view.counts
    print(f"haptics identify: {args.log}: {c['samples']} samples ({c['lost_samples']} lost), "
          f"gravity {'on' if gravity else 'off'}")
    print(format_fit(fit, model))
    print(f"wrote {write_text(args.out, text)}")
    if args.json:
        doc = {"log": args.log, "device": str(args.out), "gravity": gravity, "frames": view.counts,
               **fit.as_dict(model)}
        print(f"wrote {write_text(args.json, json.dumps(doc, indent=2, default=str) + chr(10))}")
    return 0
