"""``haptics bench app``: the control loop with and without an app, paired, in one call.

The daemon runs in this process and its app endpoint in its own (as under ``haptics daemon``),
against ``haptics sim --start-hub`` in real time in another process, placed as ``haptics bench
loop`` places them (default ``shared``), except that the emulator runs at SCHED_FIFO 5 below a FIFO
loop and blocks between its samples: spinning at normal priority, other processes of a busy
machine delayed the device's releases (chain jitter p99 ~1400 µs against 130–210 µs so, measured
here). The endpoint and the app run off the loop's CPU, at SCHED_FIFO 1 by default. One run of the loop is
cut into ``--pairs`` pairs of segments of ``--segment`` seconds each, alternating: no app, then an
app (``tools/bench/app_client.py``, a third process on the other CPUs) subscribed at 1000 Hz and
answering every state with a set_force (1000 Hz of commands) of the scenario's own desired force,
so the loop renders the same force either way. The loop's timing statistics are taken per
segment (``driver.timing`` windows, without the first ``--settle`` s of each) and merged per
condition::

    {"without_app": {"compute_us": {"p50", "p99"}, "period_jitter_us": {"p50", "p99"}, ...},
     "with_app": {... + "endpoint_cpu_pct", "states_per_s", "commands_per_s"},
     "round_trip_ms": {"p50", "p99", "n"}, "compute_p99_growth_pct", "jitter_p99_growth_us",
     "targets", "targets_met", "steal_pct", ...}

Targets (issue 20): compute p99 grows by ≤ 10 %, jitter p99 by ≤ 20 µs, round trip p50 ≤ 3 ms.
The round trip is a set_force's send until the first state message whose F_d is that force:
the mailbox (≤ 1 cycle), the cycle, the endpoint's send and both processes' websockets.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import sys
import threading
import time

import numpy as np

from tools.bench import cpu_census
from tools.bench.loop import _default_cpu, _spawn, children, resolve_placement
from tools.cli.children import stop_child

TARGETS = {"compute_p99_growth_pct": 10.0, "jitter_p99_growth_us": 20.0, "round_trip_p50_ms": 3.0}


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pairs", type=int, default=4, metavar="N", help="segment pairs (default 4)")
    p.add_argument("--segment", type=float, default=8.0, metavar="S", help="seconds per segment (default 8)")
    p.add_argument("--settle", type=float, default=1.0, metavar="S",
                   help="seconds at the start of each segment left out (default 1)")
    p.add_argument("--scenario", type=int, default=3, metavar="ID",
                   help="the paper scenario the emulator runs and the daemon renders (default 3)")
    p.add_argument("--placement", choices=("shared", "apart"), default=None,
                   help="as `haptics bench loop --placement` (default: shared where SCHED_FIFO is permitted)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="P", help="as in `haptics bench loop`")
    p.add_argument("--cpu", type=int, default=_default_cpu(), metavar="N", help="the loop's CPU (-1: none)")
    p.add_argument("--spin", type=float, default=None, metavar="S", help="the daemon's loop.spin")
    p.add_argument("--sim-spin", type=float, default=None, metavar="S", help="the emulator's --spin")
    p.add_argument("--sim-priority", type=int, default=None, metavar="P",
                   help="SCHED_FIFO priority of the emulator (default: 5 below a FIFO loop, blocking between "
                        "its samples (--sim-spin 0), so other processes cannot delay the device's releases; "
                        "0: as `haptics bench loop` places it)")
    p.add_argument("--observer", default=None, metavar="NAME",
                   help="the daemon's estimator (default: the daemon's default, auto); the dated series "
                        "in docs/app.md before 2026-12-22 ran momentum, the default then")
    p.add_argument("--control-load", type=float, default=None, metavar="DUTY",
                   help="control experiment: instead of the app, a process on the same CPUs and priority "
                        "doing JSON work for DUTY (0..1) of every millisecond (the endpoint stays idle)")
    p.add_argument("--app-priority", type=int, default=None, metavar="P",
                   help="SCHED_FIFO priority of the endpoint and the app processes, on the CPUs the loop "
                        "does not use (default 1 when the loop has SCHED_FIFO, else 0: normal scheduling; "
                        "at normal priority their latency is the scheduler's on a busy machine)")


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _merge(windows: list) -> dict:
    """One summary of several timing windows (histograms and counters summed)."""
    from driver.timing import TimingSnapshot

    w0 = windows[0]
    tot = TimingSnapshot(*(sum(getattr(w, f) for w in windows) if f not in (
        "period_min_ns", "period_max_ns", "compute_max_ns", "jitter_max_ns") else getattr(w0, f)
        for f in TimingSnapshot.__dataclass_fields__))
    s = tot.summary()
    return {"compute_us": {k: s["compute_us"][k] for k in ("p50", "p99")},
            "period_jitter_us": {k: s["period_jitter_us"][k] for k in ("p50", "p99")},
            "overrun_pct": s["overrun_pct"], "missed_frames": s["missed_frames"], "cycles": s["cycles"]}


def _process_cpu_ns(pid: int | None) -> int:
    """CPU time of all threads of a process so far (schedstat), 0 where unknown."""
    total = 0
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                total += int(f.read().split()[0])
    except (OSError, ValueError):
        return 0
    return total


def run(args: argparse.Namespace) -> dict:
    from driver.app.bridge import AppBridge
    from driver.app.shared import AppPort
    from driver.bus.transport import open_bus
    from driver.config import parse_config
    from driver.daemon import Daemon

    cpu = None if args.cpu is None or args.cpu < 0 else args.cpu
    args.floor, args.hub = 0.0, "emulator"  # what resolve_placement reads besides ours
    placement, chosen, note = resolve_placement(args, cpu)
    kids = children(placement, cpu, chosen["rt_priority"])
    sim_prio = (max(chosen["rt_priority"] - 5, 1) if chosen["rt_priority"] else 0) \
        if args.sim_priority is None else args.sim_priority
    if sim_prio:  # measured on a loaded machine: chain jitter p99 ~1400 µs spinning, 130-210 µs so
        kids["sim_prio"] = sim_prio
        if args.sim_spin is None:
            chosen["sim_spin"] = 0.0
    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
    total = args.pairs * 2 * (args.segment + 1.5) + 30.0
    sim = client = None
    try:
        sim = _spawn(["sim", "--port", str(port), "--start-hub", "--spin", str(chosen["sim_spin"]),
                      "--scenario", str(args.scenario), "--duration", str(total + 60), "--status-every", "1"],
                     kids["sim_prio"], kids["sim_cpus"])
        sim_lines: list[tuple[float, str]] = []  # (when, line): the emulator's own lateness, per second
        threading.Thread(target=lambda: sim_lines.extend((time.monotonic(), x) for x in sim.stdout),
                         daemon=True).start()
        from driver.bus.hub import hub_is_listening

        end = time.monotonic() + 30
        while not hub_is_listening(port, timeout=0.2):
            if time.monotonic() > end or sim.poll() is not None:
                raise RuntimeError(f"the emulator's hub did not start{stop_child(sim)}")
            time.sleep(0.05)
        cfg = parse_config({"scene": {"type": "profile", "scenario": args.scenario},
                            **({"observer": {"kind": args.observer}} if args.observer else {}),
                            "loop": {"status_every": 0.0, "rt_priority": chosen["rt_priority"],
                                     "spin": chosen["spin"], **({"cpu": cpu} if cpu is not None else {})}})
        app_port = AppPort()
        daemon = Daemon(open_bus(interface="socketcand", port=port), cfg, status=None, owns_bus=True,
                        app=app_port)
        others = set(os.sched_getaffinity(0)) - ({cpu} if cpu is not None else set()) or None
        app_prio = (1 if chosen["rt_priority"] else 0) if args.app_priority is None else args.app_priority
        server = AppBridge(daemon, "127.0.0.1", 0, cpus=others, rt_priority=app_prio).start()
        client = _spawn_client(server.port, int(args.scenario), others, app_prio)
        result: dict = {}
        loop = threading.Thread(target=lambda: result.update(daemon.run(duration=total)), daemon=True)
        census0, ticks0 = cpu_census.snapshot(), cpu_census.cpu_ticks()
        loop.start()
        while daemon.cycles < 500:
            if not loop.is_alive():
                raise RuntimeError(f"the loop stopped before it ran: {result}")
            time.sleep(0.05)
        segs: dict[str, list] = {"without_app": [], "with_app": []}
        late: dict[str, int] = {"without_app": 0, "with_app": 0}  # emulator releases > 0.1 ms late
        per_segment: list[dict] = []
        rtt: list[float] = []
        states = commands = 0
        ep_ns = 0
        with_s = 0.0
        for i in range(args.pairs):
            for cond in ("without_app", "with_app"):
                _say(f"bench app: pair {i + 1}/{args.pairs}, {cond.replace('_', ' ')} ({args.segment:g} s)")
                if cond == "with_app":
                    client.stdin.write(f"run {args.segment}\n" if args.control_load is None
                                       else f"burn {args.segment} {args.control_load}\n")
                    client.stdin.flush()
                time.sleep(args.settle)
                snap, cpu0, t0 = daemon.timing.snapshot(), _process_cpu_ns(server.proc.pid), time.monotonic()
                late0 = _late(sim_lines, t0)
                time.sleep(args.segment - args.settle)
                window = daemon.timing.snapshot().minus(snap)
                segs[cond].append(window)
                time.sleep(1.1)  # the emulator's next status line covers the segment's end
                n_late = _late(sim_lines, t0 + args.segment - args.settle) - late0
                late[cond] += n_late
                w = window.summary()
                per_segment.append({"condition": cond, "compute_p99_us": w["compute_us"]["p99"],
                                    "jitter_p99_us": w["period_jitter_us"]["p99"], "cycles": w["cycles"],
                                    "emulator_late_over_100us": n_late})
                if cond == "with_app":
                    ep_ns += _process_cpu_ns(server.proc.pid) - cpu0
                    with_s += time.monotonic() - t0
                    out = json.loads(client.stdout.readline())
                    if "error" in out:
                        raise RuntimeError(f"the app client failed: {out['error']}")
                    rtt += out["rtt_ms"]
                    states += out["states"]
                    commands += out["commands"]
                else:
                    time.sleep(0.3)  # the client's previous segment has surely ended
        daemon.stop()
        loop.join(10)
        steal = cpu_census.steal_pct(ticks0, cpu_census.cpu_ticks())
        other = cpu_census.others(census0, cpu_census.snapshot(), total,
                                  [os.getpid(), sim.pid, client.pid, server.proc.pid])
        server.stop()
        app_port.close()
    finally:
        if client is not None and client.poll() is None:
            client.stdin.write("quit\n")
            client.stdin.flush()
        stop_child(client)
        stop_child(sim)
    base, app = _merge(segs["without_app"]), _merge(segs["with_app"])
    base["emulator_late_over_100us"], app["emulator_late_over_100us"] = late["without_app"], late["with_app"]
    seconds = args.pairs * args.segment
    app.update(endpoint_cpu_pct=round(100.0 * ep_ns / 1e9 / max(with_s, 1e-9), 2),
               states_per_s=round(states / seconds, 1), commands_per_s=round(commands / seconds, 1))
    r = np.asarray(rtt)
    out = {
        "without_app": base, "with_app": app,
        "round_trip_ms": {"p50": float(np.percentile(r, 50)) if len(r) else None,
                          "p99": float(np.percentile(r, 99)) if len(r) else None, "n": int(len(r))},
        "compute_p99_growth_pct": 100.0 * (app["compute_us"]["p99"] / base["compute_us"]["p99"] - 1.0),
        "jitter_p99_growth_us": app["period_jitter_us"]["p99"] - base["period_jitter_us"]["p99"],
        "segments": per_segment, "pairs": args.pairs, "segment_s": args.segment, "settle_s": args.settle,
        "placement": placement, **({"placement_note": note} if note else {}),
        "control_load": args.control_load, "rt_priority": chosen["rt_priority"], "app_priority": app_prio,
        "sim_priority": kids["sim_prio"], "observer": cfg.observer,
        "sim_spin_s": chosen["sim_spin"],
        "loop_summary": {k: result.get(k) for k in ("cycles", "step_errors", "stale_events")},
        "targets": dict(TARGETS), "steal_pct": steal, "other_threads": other,
        "loadavg": os.getloadavg(),
    }
    out["targets_met"] = (out["compute_p99_growth_pct"] <= TARGETS["compute_p99_growth_pct"]
                          and out["jitter_p99_growth_us"] <= TARGETS["jitter_p99_growth_us"]
                          and out["round_trip_ms"]["p50"] is not None
                          and out["round_trip_ms"]["p50"] <= TARGETS["round_trip_p50_ms"])
    return out


def _late(lines: list[tuple[float, str]], before: float) -> int:
    """The emulator's count of releases > 0.1 ms late in its last status line before ``before``."""
    from tools.bench.loop import emulator_lateness

    text = "".join(x for t, x in list(lines) if t <= before)
    got = emulator_lateness(text)
    return got[0] if got else 0


def _spawn_client(port: int, scenario: int, cpus: set[int] | None, prio: int):
    import subprocess

    from driver.bus.rt import child_placement
    from tools.bench.loop import ROOT

    setup = child_placement(cpus, prio)
    p = subprocess.Popen([sys.executable, "-m", "tools.bench.app_client", str(port), str(scenario)],
                         cwd=ROOT,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"}, stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=setup)
    line = p.stdout.readline()
    if not re.match(r"ready", line or ""):
        raise RuntimeError(f"the app client did not start: {line}{stop_child(p)}")
    return p
