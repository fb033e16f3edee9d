"""``haptics bench memory``: is a long-running daemon's memory bounded?

Runs ``haptics sim --start-hub`` and ``haptics daemon`` as the README's tour types them (each
variant on its own hub port, all at once, ``--placement off`` so that they share the CPUs
fairly), in four variants: with and without ``--telemetry``, with and without an app client
(a stock ``websockets`` client subscribed at 1000 Hz, commanding a small force at 100 Hz). The
daemon's resident set (its process and its children: the app endpoint's process) is sampled every
``--every`` seconds; the result is the RSS at ``--early`` seconds and at the end, and the growth
between them. The target (issue 23): growth ≤ 5 MB from 1 min to 10 min (the defaults).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

VARIANTS = {
    "plain": (False, False), "telemetry": (True, False), "app": (False, True), "telemetry+app": (True, True),
}
TARGET_MB = 5.0


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=600.0, metavar="S",
                   help="how long each daemon runs (default 600 s: the 10-minute point)")
    p.add_argument("--early", type=float, default=60.0, metavar="S",
                   help="the early RSS sample (default 60 s: the 1-minute point)")
    p.add_argument("--every", type=float, default=10.0, metavar="S", help="sampling period (default 10 s)")
    p.add_argument("--variants", default=",".join(VARIANTS),
                   help=f"comma-separated subset of {', '.join(VARIANTS)} (default all, run at once)")
    p.add_argument("--port-base", type=int, default=29700, metavar="P",
                   help="hub port of the first variant; the next ones count up, app ports from P+50")


def rss_kb(pid: int) -> int:
    """Resident set of ``pid`` and its descendants [kB] (0 once gone)."""
    total = 0
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/status") as f:
                total += next((int(line.split()[1]) for line in f if line.startswith("VmRSS:")), 0)
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo.extend(int(c) for c in f.read().split())
        except (FileNotFoundError, ProcessLookupError, StopIteration):
            continue
    return total


def _app_client(port: int, stop: threading.Event, counts: dict) -> None:
    from websockets.sync.client import connect

    deadline = time.monotonic() + 180  # a loaded machine takes a while to start four daemons
    while not stop.is_set():
        try:
            ws = connect(f"ws://127.0.0.1:{port}/ws", open_timeout=2)
            break
        except OSError:
            if time.monotonic() > deadline:
                counts["error"] = "the app endpoint never answered"
                return
            time.sleep(0.5)
    with ws:
        ws.send('{"type": "subscribe", "rate": 1000}')
        last = 0.0
        while not stop.is_set():
            try:
                ws.recv(1)
            except TimeoutError:
                continue
            counts["states"] = counts.get("states", 0) + 1
            now = time.monotonic()
            if now - last >= 0.01:
                ws.send('{"type": "set_force", "force": [0.0, 0.0, -0.5]}')
                counts["commands"] = counts.get("commands", 0) + 1
                last = now


def _start(name: str, hub: int, app: int, telemetry: Path | None) -> dict:
    haptics = [sys.executable, "-m", "tools.cli"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.PIPE}
    sim = subprocess.Popen(haptics + ["sim", "--start-hub", "--port", str(hub), "--scenario", "3", "--truth",
                                      "--placement", "off"], **quiet)
    time.sleep(2.0)
    cmd = haptics + ["daemon", "--port", str(hub), "--placement", "off", "--quiet", "--app-port", str(app)]
    if telemetry is not None:
        cmd += ["--telemetry", str(telemetry)]
    daemon = subprocess.Popen(cmd, **quiet)
    return {"name": name, "sim": sim, "daemon": daemon, "samples": []}


def run(args: argparse.Namespace) -> dict:
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [n for n in names if n not in VARIANTS]
    if bad:
        raise SystemExit(f"haptics bench memory: --variants: unknown {bad[0]!r} "
                         f"(expected {', '.join(VARIANTS)})")
    if not 0 < args.early < args.duration:
        raise SystemExit("haptics bench memory: --early must lie between 0 and --duration")
    tmp = Path(tempfile.mkdtemp(prefix="haptics-memory-"))
    runs, clients, stop = [], [], threading.Event()
    for i, name in enumerate(names):
        tel, app = VARIANTS[name]
        app_port = args.port_base + 50 + i
        r = _start(name, args.port_base + i, app_port, tmp / f"{i}.npz" if tel else None)
        r["counts"] = {}
        if app:
            t = threading.Thread(target=_app_client, args=(app_port, stop, r["counts"]), daemon=True)
            t.start()
            clients.append(t)
        runs.append(r)
    t0 = time.monotonic()
    try:
        while (now := time.monotonic() - t0) <= args.duration + 0.5 * args.every:
            # sampled while the daemons run (they stop only after): the end sample is a running one
            for r in runs:
                if r["daemon"].poll() is None:
                    r["samples"].append((round(now, 1), rss_kb(r["daemon"].pid)))
            print(f"haptics bench memory: {now:5.0f} s " + ", ".join(
                f"{r['name']} {r['samples'][-1][1] / 1024:.1f} MB" for r in runs if r["samples"]),
                file=sys.stderr, flush=True)
            time.sleep(args.every)
    finally:
        stop.set()
        for r in runs:
            for p in (r["daemon"], r["sim"]):
                if p.poll() is None:
                    p.terminate()
                p.wait(timeout=30)
    out: dict = {"duration_s": args.duration, "early_s": args.early, "target_growth_mb": TARGET_MB,
                 "variants": {}}
    for r in runs:
        s = r["samples"]
        early = next((kb for t, kb in s if t >= args.early), None)
        end = s[-1][1] if s else None
        err = r["daemon"].stderr.read().decode(errors="replace").strip().splitlines()
        v = {"rss_early_mb": early and round(early / 1024, 2), "rss_end_mb": end and round(end / 1024, 2),
             "samples_kb": s, "daemon_exit": r["daemon"].returncode, **r["counts"]}
        if early and end:
            v["growth_mb"] = round((end - early) / 1024, 2)
            half = next((kb for t, kb in s if t >= args.duration / 2), end)
            v["growth_last_half_mb"] = round((end - half) / 1024, 2)  # a warm-up ends, a leak does not
            v["bounded"] = (v["growth_mb"] <= TARGET_MB and s[-1][0] >= 0.9 * args.duration
                            and r["daemon"].returncode == 0 and (not VARIANTS[r["name"]][1]
                                                                  or r["counts"].get("states", 0) > 0))
        if err:
            v["daemon_stderr_tail"] = err[-3:]
        out["variants"][r["name"]] = v
    out["all_bounded"] = all(v.get("bounded", False) for v in out["variants"].values())
    json.dumps(out)
    return out


def markdown_run(result: dict) -> str:
    from tools.markdown import table

    keys = ("rss_early_mb", "rss_end_mb", "growth_mb", "growth_last_half_mb", "bounded")
    rows = [(name, *(v.get(k) for k in keys)) for name, v in result["variants"].items()]
    return table(["variant", f"RSS at {result['early_s']:g} s [MB]",
                  f"RSS at {result['duration_s']:g} s [MB]", "growth [MB]", "of it in the last half [MB]",
                  f"≤ {result['target_growth_mb']:g} MB"], rows)
