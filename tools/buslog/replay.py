"""``haptics replay LOG [--estimators LIST] [--device FILE] [--config FILE] [--json PATH] [--plots DIR]
[--out PATH]``: estimators over a recorded bus log, no device needed.

Reads any log python-can reads (blf, asc, log, csv: ``can.LogReader``), decodes it with the DBC's
codec as the daemon does live (tools/buslog/logread.py: ENCODER samples through the daemon's
DeviceClient, the BRAKE_CMD frames that were sent, BRAKE_STATUS, heartbeats, TRUTH), and runs each
estimator over it (tools/buslog/replay_run.py). Lost frames advance the sample number by the
counter, duplicated or old ones are discarded, reboots resynchronise — the daemon's own rules —
and the counts are printed.

``--config`` is the daemon configuration the log was recorded with (its scene, loop period,
velocity filter, observer); the estimator it names replays *closed* (its own controller recomputes
the commands, checked against the logged ones: the daemon's telemetry, sample for sample), every
other one *logged* (told the commands that were sent). Default estimators: the config's.

With TRUTH frames in the log (the emulator's ``--truth``) it prints Table 3 for each estimator.
Without them it writes the estimates to ``--out`` (.npz or .csv; default ``LOG_replay.npz`` beside
the log) and figures to ``--plots`` (default ``LOG_replay/``). Every output is written whole or not
at all. Exit 2 for a bad argument, config or device file, 1 for a log that cannot be used (one line
naming the file and why).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from tools.buslog.logread import HostView, LogError, host_view, read_frames
from tools.buslog.replay_run import METRICS, Replay, replay

OUT_FORMATS = (".npz", ".csv")


def add_parser(sub: argparse._SubParsersAction) -> None:
    from driver.bus.transport import parse_int

    p = sub.add_parser("replay", help="run estimators over a recorded bus log (Table 3 with TRUTH frames)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG", help="a CAN log (.blf, .asc, .log, .csv, ...)")
    p.add_argument("--estimators", metavar="LIST",
                   help="comma-separated estimator names (default: the config's)")
    p.add_argument("--config", metavar="FILE.toml", help="the daemon configuration the log was recorded with")
    p.add_argument("--device", metavar="FILE.toml",
                   help="the device file (default: the config's, else the paper's)")
    p.add_argument("--node-base", type=parse_int, metavar="ID", help="the recorded device's node base")
    p.add_argument("--json", metavar="PATH", help="write the counts and each estimator's row as JSON")
    p.add_argument("--out", metavar="PATH", help="write the estimates (.npz or .csv)")
    p.add_argument("--plots", metavar="DIR", help="write the estimates' figure here")
    p.add_argument("--watchdog", type=int, default=5, metavar="N",
                   help="samples the brake node holds a command without a new one "
                   "(default 5, the protocol's)")
    p.set_defaults(func=run)


def _config(args):
    from dataclasses import replace

    from driver.config import load_config, parse_config

    if args.config:
        cfg = load_config(args.config, args.device)
    else:
        cfg = parse_config({}, "<defaults>", args.device)
    return replace(cfg, node_base=args.node_base) if args.node_base is not None else cfg


def _columns(view: HostView, reps: list[Replay]) -> dict[str, np.ndarray]:
    cols = {"t": view.t, "k": view.k, "counter": view.counter, "delta": view.delta, "theta": view.theta,
            "command": view.command}
    if view.has_truth:
        cols["F_true"] = view.F_true
    for r in reps:
        cols[f"F_hat_{r.estimator}"] = r.F_hat
        cols[f"theta_dot_{r.estimator}"] = r.theta_dot
        cols[f"x_{r.estimator}"] = r.x
    return cols


def write_estimates(path: Path, view: HostView, reps: list[Replay]) -> Path:
    from tools.atomic import atomic_path

    cols = _columns(view, reps)
    with atomic_path(path) as part:
        if path.suffix.lower() == ".npz":
            np.savez(part, **cols)
        else:
            names, blocks = [], []
            for k, v in cols.items():
                v = np.asarray(v, dtype=float).reshape(len(view.k), -1)
                names += [k] if v.shape[1] == 1 else [f"{k}_{i}" for i in range(v.shape[1])]
                blocks.append(v)
            np.savetxt(part, np.hstack(blocks), delimiter=",", header=",".join(names), comments="",
                       fmt="%.17g")
    return path


def plot(path: Path, view: HostView, reps: list[Replay]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tools.atomic import atomic_path

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(10, 7))
    for i, ax in enumerate(axes):
        if view.has_truth:
            ax.plot(view.t, view.F_true[:, i], "k", lw=1.5, label="true (TRUTH frames)")
        for r in reps:
            ax.plot(view.t, r.F_hat[:, i], lw=0.9, label=f"{r.estimator} ({r.mode})")
        ax.set_ylabel(f"F{'xyz'[i]} [N]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("device time k·dt [s]")
    fig.suptitle("haptics replay: estimated user force")
    fig.tight_layout()
    with atomic_path(path) as part:
        fig.savefig(part, dpi=110)
    plt.close(fig)
    return path


def format_rows(reps: list[Replay]) -> str:
    lines = [f"{'estimator':<9} {'mode':<7} {'samples':>7} | {'mean dir°':>9} {'max dir°':>9} {'mag %':>7} | "
             f"{'edges excl. dir° / mag %':>24} | commands",
             "-" * 96]
    for r in reps:
        m = r.metrics or {}
        ex = m.get("edges_excluded")
        exs = f"{ex['mean_direction_error_deg']:.2f} / {ex['mean_magnitude_error_pct']:.2f}" if ex else "–"
        cmds = (f"{r.commands_reproduced[0]}/{r.commands_reproduced[1]} recomputed equal"
                if r.commands_reproduced is not None else "the logged ones")
        lines.append(f"{r.estimator:<9} {r.mode:<7} {m.get('samples', 0):>7} | "
                     f"{m.get('mean_direction_error_deg', float('nan')):9.2f} "
                     f"{m.get('max_direction_error_deg', float('nan')):9.2f} "
                     f"{m.get('mean_magnitude_error_pct', float('nan')):7.2f} | {exs:>24} | {cmds}")
    return "\n".join(lines)


def format_counts(c: dict) -> str:
    b = c["brake_cmd"]
    rej = {k: v for k, v in b.items() if k != "accepted" and v}
    return (f"{c['samples']} samples from {c['encoder_frames']} ENCODER frames ({c['lost_samples']} lost, "
            f"{c['stale_or_duplicate_encoder_frames']} duplicated or old discarded, {c['resyncs']} resyncs, "
            f"{c['glitches']} glitches); {c['truth_frames']} TRUTH frames; BRAKE_CMD {b['accepted']} accepted"
            + (f", rejected {rej}" if rej else "") + f" ({c['answered_samples']} samples answered); "
            f"heartbeats {c['heartbeats']}; {c['other_frames']} frames of other IDs")


def run(args: argparse.Namespace) -> int:
    from driver.config import ConfigError
    from estimator.registry import NAMES

    err = sys.stderr
    try:
        cfg = _config(args)
        names = [e.strip() for e in (args.estimators or cfg.observer).split(",") if e.strip()]
        bad = [e for e in names if e not in NAMES]
        if bad or not names:
            raise ConfigError(f"--estimators: unknown {bad[0] if bad else '(none)'!r} "
                              f"(expected {', '.join(NAMES)})")
        for opt in ("out",):
            v = getattr(args, opt)
            if v and Path(v).suffix.lower() not in OUT_FORMATS:
                raise ConfigError(f"--{opt}: expected a file name ending in .npz or .csv, got {v!r}")
        if args.watchdog < 1:
            raise ConfigError(f"--watchdog: expected ≥ 1 sample, got {args.watchdog}")
    except (ConfigError, ValueError) as e:
        print(f"haptics replay: {e}", file=err)
        return 2
    from driver.protocol import NodeIds

    params = cfg.params()
    try:
        view = host_view(read_frames(args.log), NodeIds(cfg.node_base), encoder_bits=cfg.encoder_bits,
                         offsets=params.encoder_offsets, dt=cfg.dt, stale_limit=cfg.stale_limit,
                         watchdog=args.watchdog, firmware=cfg.firmware, source=args.log)
    except LogError as e:
        print(f"haptics replay: {e}", file=err)
        return 1
    reps = [replay(view, cfg, name) for name in names]
    print(f"haptics replay: {args.log}, node base 0x{cfg.node_base:03X}"
          + (f", device {cfg.device.source}" if cfg.device is not None else "")
          + f", config {cfg.source}")
    print(format_counts(view.counts))
    print(format_rows(reps))
    if not view.has_truth:
        print("no TRUTH frames in the log: no Table 3; the estimates are written instead")
    log = Path(args.log)
    out = args.out or (None if view.has_truth else str(log.with_name(log.stem + "_replay.npz")))
    plots = args.plots or (None if view.has_truth else str(log.with_name(log.stem + "_replay")))
    if out:
        print(f"wrote {write_estimates(Path(out), view, reps)}")
    if plots:
        print(f"wrote {plot(Path(plots) / 'replay.png', view, reps)}")
    if args.json:
        from tools.atomic import write_text

        doc = {"log": str(log), "node_base": cfg.node_base, "config": cfg.source,
               "device": cfg.device.source if cfg.device is not None else None,
               "frames": view.counts, "estimators": [r.row() for r in reps], "metrics": list(METRICS)}
        print(f"wrote {write_text(args.json, json.dumps(doc, indent=2, default=str) + chr(10))}")
    return 0
