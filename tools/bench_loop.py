"""``haptics bench loop``: the control daemon in real time against the emulator in ANOTHER process.

Starts ``haptics sim --start-hub`` (real-time clock; the emulator drives the hub in its own
thread, like a device on a kernel CAN bus) as a subprocess — or, with ``--hub process``, a separate
``haptics hub`` too — runs the daemon in this process on it for ``--duration`` seconds (default 30)
and reports the daemon's timing statistics (driver/timing.py)::

    {"compute_us": {"p50", "p99", "max"}, "period_jitter_us": {"p50", "p99", "max"},
     "overrun_pct": ..., "cycles": ..., + missed/stale frames, stale events, the emulator's own
     lateness, the machine's load average before and after}

Targets on the 2-core development VM: compute p99 ≤ 200 µs, jitter p99 ≤ 100 µs, overruns
≤ 0.1 % (goals 150 µs, 50 µs, 0.01 %). First, ``--floor`` seconds of the machine-floor probe
(tools/machine_floor.py: a do-nothing 1 kHz loop with a 50 µs workload, same definitions, and the
stalls a busy loop sees) go into ``"machine_floor"``: when the floor itself misses a target
(``"machine_floor_meets_targets": false``), no program on this machine can meet it at that time.
Then ``--floor`` seconds of the two-process chain floor (``chain_probe``: a do-nothing sender
process busy-waiting to 1 kHz deadlines, this process busy-polling the socket on the daemon's CPU)
go into ``"chain_floor"``: the least period jitter a host can see from a device in another
process right now (``"chain_floor_meets_jitter_target"``). ``"other_threads"`` names the threads
outside the bench's own processes that took the most CPU during the daemon's run
(tools/cpu_census.py): on 2 vCPUs with both processes spinning, each of their wake-ups preempts one.
The jitter is what the daemon sees: the emulator's
wall-clock lateness plus the TCP hop(s) through the hub plus the daemon's wake-up, so it measures
the whole chain, and a loaded machine shows up in it first — hence the load average in the output.

Defaults (each measured to help here, 2 vCPUs): the daemon's loop pinned to the last CPU and the
emulator kept off it; both poll instead of blocking before their deadlines (``--spin``,
``--sim-spin``: a blocked process on this VM wakes up to ~0.4 ms late about 1 % of the time);
normal priority (SCHED_FIFO made both worse: a FIFO spinner starves the kernel's own work).
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

from tools import cpu_census
from tools.children import stop_child

ROOT = Path(__file__).resolve().parents[1]


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=30.0, metavar="S", help="seconds of loop (default 30)")
    p.add_argument("--scenario", default="3", metavar="ID",
                   help="scenario the emulator runs and the daemon renders (default 3: controller on)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="P",
                   help="SCHED_FIFO priority for the daemon's loop, the emulator and the hub "
                   "(default 0: off; refused -> normal priority)")
    p.add_argument("--cpu", type=int, default=_default_cpu(), metavar="N",
                   help="pin the daemon's loop to CPU N and keep the emulator (and hub) off it "
                   f"(default {_default_cpu()}: the last CPU; -1: no pinning)")
    p.add_argument("--hub", choices=("process", "emulator"), default="emulator",
                   help="where the hub runs: inside the emulator, driven by its own thread (default: "
                        "two processes, like a device on SocketCAN), or in a third process")
    p.add_argument("--spin", type=float, default=0.0009, metavar="S",
                   help="the daemon's loop.spin: poll instead of blocking this long before a frame is due "
                   "(default 0.0009; 0: block)")
    p.add_argument("--sim-spin", type=float, default=0.00055, metavar="S",
                   help="the emulator's --spin: poll instead of blocking this long before it computes a "
                   "sample (default 0.00055; 0: block)")
    p.add_argument("--floor", type=float, default=5.0, metavar="S",
                   help="seconds of each machine-floor probe run first (one process, then two: "
                   "tools/machine_floor.py; 0: skip)")
    p.add_argument("--telemetry", metavar="PATH", help="also write the daemon's telemetry here")
    p.add_argument("--log-can", metavar="FILE",
                   help="also record the bus, as `haptics daemon --log-can` does (a `haptics log` child)")


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)  # progress: stdout carries the JSON


def _default_cpu() -> int:
    if not hasattr(os, "sched_getaffinity"):  # not Linux: no pinning
        return -1
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[-1] if len(cpus) > 1 else -1


def _spawn(args: list[str], rt_priority: int = 0, avoid_cpu: int | None = None) -> subprocess.Popen:
    """A ``haptics`` child; with ``avoid_cpu`` it may run on every CPU but that one (the loop's)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    def setup() -> None:  # runs in the child before exec; a refusal leaves it as it was
        if rt_priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            except OSError:
                pass
        if avoid_cpu is not None:
            others = os.sched_getaffinity(0) - {avoid_cpu}
            if others:
                os.sched_setaffinity(0, others)

    return subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=setup if (rt_priority or avoid_cpu is not None) else None)


#: the issue's targets on this machine (goals: 150 µs, 50 µs, 0.01 %)
TARGETS = {"compute_p99_us": 200, "jitter_p99_us": 100, "overrun_pct": 0.1}


_LATE = re.compile(r"late>0\.1ms=(\d+) late>0\.5ms=(\d+) max=([\d.]+)ms")


def emulator_lateness(sim_out: str) -> tuple[int, int, float] | None:
    """(releases late > 0.1 ms, > 0.5 ms, the latest [ms]) from the emulator's LAST status line
    (its counts are totals since start; the final ``done:`` line has the whole run's)."""
    found = _LATE.findall(sim_out)
    if not found:
        return None
    a, b, c = found[-1]
    return int(a), int(b), float(c)


def _jitter_ok(t: dict) -> bool:
    return t["period_jitter_us"]["p99"] <= TARGETS["jitter_p99_us"]


def _meets(t: dict) -> bool:
    return (t["compute_us"]["p99"] <= TARGETS["compute_p99_us"] and _jitter_ok(t)
            and t["overrun_pct"] <= TARGETS["overrun_pct"])


def run(args: argparse.Namespace) -> dict:
    from driver.config import parse_config
    from driver.daemon import Daemon
    from driver.transport import open_bus

    load_before = os.getloadavg()
    floor = None
    chain = None
    prio = args.rt_priority
    cpu = None if args.cpu is None or args.cpu < 0 else args.cpu
    if args.floor > 0:  # the same machine, the same minute, nothing else running yet
        from tools.machine_floor import chain_probe, probe

        _say(f"bench loop: machine floor, one process ({args.floor:g} s)")
        floor = probe(args.floor)
        _say(f"bench loop: machine floor, two processes ({args.floor:g} s)")
        chain = chain_probe(args.floor, cpu)
    sim_timing = ["--spin", str(args.sim_spin)]
    # the chain device -> hub -> daemon -> hub -> device: the hub (pure forwarding) above the daemon,
    # the emulator (which spins before each deadline) below it, so a spin never delays a cycle
    hub = None
    sim = None
    try:
        if args.hub == "process":
            hub = _spawn(["hub", "--port", "0"], min(prio + 1, 99) if prio else 0, cpu)
            assert hub.stdout is not None
            line = hub.stdout.readline()
            m = re.search(r"127\.0\.0\.1:(\d+)", line)
            if not m:
                raise RuntimeError(f"hub did not start: {line!r}{stop_child(hub)}")
            port = int(m.group(1))
        else:
            with socket.socket() as so:  # a free port for the emulator's own hub
                so.bind(("127.0.0.1", 0))
                port = so.getsockname()[1]
        scenario = int(args.scenario) if str(args.scenario).isdigit() else args.scenario
        cfg = parse_config({"scene": {"type": "profile", "scenario": scenario},
                            "loop": {"status_every": 0.0, "rt_priority": args.rt_priority,
                                     "spin": args.spin, **({"cpu": cpu} if cpu is not None else {})}})
        hub_args = ["--start-hub"] if args.hub == "emulator" else []
        if args.hub == "emulator":  # the emulator (and its hub) first; the daemon joins it
            sim = _spawn(["sim", "--port", str(port), *hub_args, *sim_timing,
                          "--scenario", str(args.scenario),
                          "--duration", str(args.duration + 60.0), "--status-every", "1"],
                         max(prio - 1, 1) if prio else 0, cpu)
            from driver.hub import hub_is_listening

            end = time.monotonic() + 30.0
            while not hub_is_listening(port, timeout=0.2):
                if time.monotonic() > end or sim.poll() is not None:
                    raise RuntimeError(f"the emulator's hub did not start{stop_child(sim)}")
                time.sleep(0.05)
        bus = open_bus(interface="socketcand", port=port)
        recorders = []
        if args.log_can:  # as `haptics daemon --log-can` does it on the hub: a child process
            from tools.cli_daemon import LogProcess

            recorders.append(LogProcess(["--interface", "socketcand", "--port", str(port)], args.log_can))
        daemon = Daemon(bus, cfg, telemetry=args.telemetry, status=None, owns_bus=True,
                        recorders=recorders)  # warms up here, before the device starts
        if sim is None:
            sim = _spawn(["sim", "--port", str(port), *sim_timing, "--scenario", str(args.scenario),
                          "--duration", str(args.duration + 60.0), "--status-every", "1"],
                         max(prio - 1, 1) if prio else 0, cpu)
        assert sim.stdout is not None
        for line in sim.stdout:  # measure from the emulator's steady state, not its start-up
            if line.startswith("t="):
                break
        else:
            raise RuntimeError("the emulator exited before running")
        _say(f"bench loop: daemon against the emulator ({args.duration:g} s)")
        ours = [os.getpid(), sim.pid, *([hub.pid] if hub is not None else []),
                *(r.proc.pid for r in recorders if r.proc is not None)]
        census0, t_census = cpu_census.snapshot(), time.monotonic()
        summary = daemon.run(duration=args.duration)
        other_threads = cpu_census.others(census0, cpu_census.snapshot(), time.monotonic() - t_census, ours)
    finally:
        sim_out = stop_child(sim) if sim is not None else ""
        if hub is not None:
            stop_child(hub)
    done = emulator_lateness(sim_out)
    out = {
        "compute_us": summary["compute_us"],
        "period_jitter_us": summary["period_jitter_us"],
        "overrun_pct": summary["overrun_pct"],
        "cycles": summary["cycles"],
        "duration_s": args.duration,
        "period_us": summary["period_us"],
        "missed_frames": summary["missed_frames"],
        "stale_frames": summary["stale_frames"],
        "stale_events": summary["stale_events"],
        "timeouts": summary["timeouts"],
        "rt": summary["rt"],
        "scenario": args.scenario,
        "log_can": bool(args.log_can),
        "emulator_late_over_100us": done[0] if done else None,
        "emulator_late_over_500us": done[1] if done else None,
        "emulator_max_late_ms": done[2] if done else None,
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "targets": dict(TARGETS),
        "machine_floor": floor,
        "chain_floor": chain,
        "other_threads": other_threads,
    }
    out["targets_met"] = _meets(out)
    if floor is not None:
        out["machine_floor_meets_targets"] = _meets(floor)
    if chain is not None:
        out["chain_floor_meets_jitter_target"] = _jitter_ok(chain)
    return out
