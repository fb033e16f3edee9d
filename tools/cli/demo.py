"""``haptics demo``: the emulator and the daemon on the built-in default bus, the paper's scenarios.

What it does, with no arguments:

1. uses the hub on 127.0.0.1:29536 (the built-in default bus, channel vcan0) — starts one in a
   child process if none is listening;
2. records the bus with ``haptics log`` (another process) into ``OUT/can.blf``;
3. for each of the paper's scenarios: starts the device emulator (``haptics sim --lockstep --truth``,
   another process, 14-bit staggered encoders) and runs the control daemon in this process, one
   ControlStep per encoder frame, until the scenario's duration; the daemon's telemetry (θ, θ̇, x,
   F̂, commands, timing, and the true force from the simulator's TRUTH frames) goes to
   ``OUT/telemetry_S<N>.npz``;
4. prints Table 3 beside the paper and writes ``OUT/summary.json`` and one figure per scenario.

Each scenario runs once per observer of ``--observer`` (default ``auto,ndo``: ``auto``, the one
configuration for every task, beside the paper-like ``ndo``), so the table shows both beside the
paper.

Sensing is what a real device gives the host: quantised encoder angles through the bus and a
Kalman velocity filter — no true velocity anywhere on the host side — so the numbers are those of
``haptics report --sensing encoder_kalman`` for the same observer, not the ideal-sensing Table 3.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from driver.bus.hub import DEFAULT_PORT, hub_is_listening
from driver.bus.transport import open_bus
from driver.config import parse_config
from driver.daemon import Daemon
from estimator.metrics import table3
from estimator.registry import NAMES
from estimator.scenario import paper_scenarios
from tools.cli.children import stop_child

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="emulator + daemon on the default bus: the paper's scenarios end to end",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", metavar="DIR", help="output folder (default: ./haptics-demo-<date-time>)")
    p.add_argument("--scenarios", default="1,2,3,4,5,6", metavar="LIST",
                   help="comma-separated paper scenario ids (default: all six)")
    p.add_argument("--observer", default="auto,ndo", metavar="LIST",
                   help=f"comma-separated daemon observers from {','.join(NAMES)}, each run on every "
                        "scenario (default: auto,ndo — auto beside the paper's NDO with its paper-like gain)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"hub port on 127.0.0.1 (default {DEFAULT_PORT}, the built-in default bus)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="device time per scenario [s] (default: each scenario's own duration)")
    p.add_argument("--markdown", metavar="PATH[#BLOCK]",
                   help="also write the table as markdown (for the docs): a whole file, or the block "
                        "between '<!-- BLOCK -->' and '<!-- /BLOCK -->' of a file")
    p.add_argument("--device", metavar="FILE.toml",
                   help="a device file: the emulated device's parameters and the daemon's model "
                   "(docs/devices.md; default: the paper's device)")
    p.set_defaults(func=run)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "tools.cli", *args]


def _wait_listening(port: int, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if hub_is_listening(port, timeout=0.2):
            return
        if proc.poll() is not None:
            raise RuntimeError(f"the hub exited with status {proc.returncode}: {proc.stdout.read()}")
        time.sleep(0.05)
    raise RuntimeError(f"no hub listening on 127.0.0.1:{port} after {timeout:.0f} s")


def _bus_scenario(scn, sid: int, observer: str, port: int, n: int, out: Path, bar: tqdm, env: dict,
                  tag: str = "", device: str | None = None) -> dict:
    """One scenario through the bus: the daemon here, the emulator in a child process (``tag``: a
    suffix of its telemetry and figure files)."""
    cfg = parse_config({
        "scene": {"type": "profile", "scenario": sid},
        "observer": {"kind": observer},
        "velocity": {"filter": "kalman"},
        "device": {"heartbeat_timeout": 60.0},
        # lockstep: the device waits for each command, so no timer and no stale limit in between
        "loop": {"stale_limit": 30.0, "frame_timeout": 30.0, "status_every": 0.0},
        "telemetry": {"path": str(out / f"telemetry_S{sid}{tag}.npz")},
    }, device=device)
    # the daemon joins the bus first: the device's first frames go to whoever is already on it
    daemon = Daemon(open_bus(interface="socketcand", port=port), cfg, status=None, owns_bus=True)
    sim = subprocess.Popen(
        _cli("sim", "--interface", "socketcand", "--channel", "vcan0", "--port", str(port),
             "--scenario", str(sid), "--truth", "--stagger", "--lockstep", "--lockstep-timeout", "30",
             "--status-every", "0", *(("--device", device) if device else ()),
             "--node-base", hex(cfg.node_base)),
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    done = threading.Event()

    def progress() -> None:
        last = 0
        while not done.wait(0.2):
            c = min(daemon.cycles, n)
            bar.update(c - last)
            last = c
        bar.update(n - last)

    th = threading.Thread(target=progress, daemon=True)
    th.start()
    try:
        summary = daemon.run(n_cycles=n)
    finally:
        done.set()
        th.join()
        sim_out = stop_child(sim, signal.SIGTERM, timeout=20.0)
    if sim.returncode not in (0, -signal.SIGTERM):
        raise RuntimeError(f"the emulator for S{sid} failed (status {sim.returncode}):\n{sim_out}")
    with np.load(out / f"telemetry_S{sid}{tag}.npz") as z:
        tel = {k: z[k] for k in z.files}
    ok = ~np.isnan(tel["F_true"]).any(axis=1)
    if not ok.any():
        raise RuntimeError(f"S{sid}: no TRUTH frames reached the daemon")
    t, F_true, F_hat = tel["t"][ok], tel["F_true"][ok], tel["F_hat"][ok]
    edges = [e + t[0] for e in scn.force.edges(scn.duration)]
    row = {"scenario": sid, "estimator": observer, "sensing": "encoder_kalman",
           "encoder_bits": cfg.encoder_bits,
           **{k: v for k, v in table3(t, F_true, F_hat).items() if k in KEYS},
           "edges_excluded": {k: v for k, v in table3(t, F_true, F_hat, edges, scn.edge_window).items()
                              if k in KEYS},
           "cycles": summary["cycles"], "compute_us_p99": summary.get("compute_us", {}).get("p99"),
           "samples_with_truth": int(ok.sum())}
    if scn.paper is not None:
        row["paper"] = {k: getattr(scn.paper, k) for k in KEYS}
    from tools.report.figures import plot_bus_run

    plot_bus_run(t, F_true, F_hat, tel["F_d"][ok], scn, observer, out / f"scenario_{sid}{tag}.png")
    return row


def run(args) -> int:
    t_start = time.perf_counter()
    S = paper_scenarios()
    try:
        ids = [int(x) for x in args.scenarios.split(",") if x.strip()]
        bad = [i for i in ids if i not in S]
        if bad or not ids:
            raise ValueError
    except ValueError:
        print(f"haptics demo: error: --scenarios: expected ids among {', '.join(map(str, S))}, "
              f"got {args.scenarios!r}", file=sys.stderr)
        return 2
    if args.device:  # before any process starts
        from estimator.device_file import DeviceFileError, load_device

        try:
            load_device(args.device)
        except DeviceFileError as err:
            print(f"haptics demo: error: {err}", file=sys.stderr)
            return 2
    observers = [o.strip() for o in args.observer.split(",") if o.strip()]
    bad = [o for o in observers if o not in NAMES]
    if bad or not observers:
        print(f"haptics demo: error: --observer: expected names among {', '.join(NAMES)}, "
              f"got {args.observer!r}", file=sys.stderr)
        return 2
    if args.markdown:  # a bad target fails now, not after the run
        from tools.markdown import MarkdownTargetError, check

        try:
            check(args.markdown)
        except MarkdownTargetError as err:
            print(f"haptics demo: error: {err}", file=sys.stderr)
            return 2
    out = Path(args.out or f"haptics-demo-{time.strftime('%Y%m%d-%H%M%S')}").resolve()
    out.mkdir(parents=True, exist_ok=True)
    print(f"output folder: {out}")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    hub = logger = None
    rows = []
    try:
        if hub_is_listening(args.port):
            print(f"using the hub already listening on 127.0.0.1:{args.port}")
        else:
            hub = subprocess.Popen(_cli("hub", "--port", str(args.port), "--placement", "off"), cwd=ROOT,
                                   env=env,
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            _wait_listening(args.port, hub)
            print(f"started a hub on 127.0.0.1:{args.port} (channel vcan0)")
        logger = subprocess.Popen(
            _cli("log", "--interface", "socketcand", "--channel", "vcan0", "--port", str(args.port),
                 str(out / "can.blf")), cwd=ROOT, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        scns = {i: (S[i] if args.duration is None else S[i].with_(duration=args.duration)) for i in ids}
        n_of = {i: int(round(s.duration / s.dt)) for i, s in scns.items()}
        with tqdm(total=sum(n_of.values()) * len(observers), unit="sample", unit_scale=True,
                  file=sys.stderr, desc="through the bus") as bar:
            for i in ids:
                for obs in observers:
                    bar.set_postfix_str(f"S{i} {obs}")
                    rows.append(_bus_scenario(scns[i], i, obs, args.port, n_of[i], out, bar, env,
                                              tag="" if obs == observers[0] else f"_{obs}",
                                              device=args.device))
    except (RuntimeError, OSError) as err:
        print(f"haptics demo: error: {err}", file=sys.stderr)
        return 1

    finally:
        log_out = stop_child(logger, signal.SIGINT, timeout=20.0)
        stop_child(hub, signal.SIGINT, timeout=20.0)
    print(format_rows(rows))
    wall = time.perf_counter() - t_start
    doc = {"rows": rows, "wall_s": wall, "bus": f"socketcand 127.0.0.1:{args.port} vcan0",
           "can_log": str(out / "can.blf"), "logger": log_out.strip().splitlines()[-1:]}
    (out / "summary.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(f"\nsensing: 14-bit encoders through the bus + Kalman velocity (no true velocity on the host); "
          f"observers: {', '.join(observers)}; true force from the simulator's TRUTH frames")
    if log_out.strip():
        print(f"CAN log: {out / 'can.blf'} ({log_out.strip().splitlines()[-1]})")
    print(f"telemetry, figures and summary.json in {out}  ({wall:.0f} s)")
    if args.markdown:
        from tools.markdown import provenance, write

        text = provenance(getattr(args, "argv", None), f"{wall:.0f} s wall") + "\n\n" + markdown_rows(rows)
        print(f"wrote {write(args.markdown, text)}")
    return 0


def markdown_rows(rows: list[dict]) -> str:
    """The demo's table for the docs: each observer's Table 3 row beside the paper's."""
    from tools.markdown import table

    def f(v: object) -> str:
        return "–" if v is None else f"{v:.2f}"

    out = []
    for r in rows:
        p = r.get("paper") or {}
        out.append((r["scenario"], r["estimator"], f(r["mean_direction_error_deg"]),
                    f(r["max_direction_error_deg"]), f(r["mean_magnitude_error_pct"]),
                    f"{f(p.get('mean_direction_error_deg'))} / {f(p.get('max_direction_error_deg'))} / "
                    f"{f(p.get('mean_magnitude_error_pct'))}"))
    return table(["S", "estimator", "mean dir °", "max dir °", "mag %", "paper mean ° / max ° / mag %"], out)


def format_rows(rows: list[dict]) -> str:
    lines = [f"{'S':>3} {'estimator':<9} | {'mean dir°':>9} {'max dir°':>9} {'mag %':>7} | "
             f"{'paper mean°':>11} {'max°':>6} {'mag%':>6} | {'edges excl. mean°':>17}",
             "-" * 86]
    for r in rows:
        p = r.get("paper") or {}
        lines.append(
            f"{r['scenario']:>3} {r['estimator']:<9} | {r['mean_direction_error_deg']:9.2f} "
            f"{r['max_direction_error_deg']:9.2f} {r['mean_magnitude_error_pct']:7.2f} | "
            f"{p.get('mean_direction_error_deg', float('nan')):11.2f} "
            f"{p.get('max_direction_error_deg', float('nan')):6.2f} "
            f"{p.get('mean_magnitude_error_pct', float('nan')):6.2f} | "
            f"{r['edges_excluded']['mean_direction_error_deg']:17.2f}")
    return "\n".join(lines)
