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
(tools/bench/machine_floor.py: a do-nothing 1 kHz loop with a 50 µs workload, same definitions, and the
stalls a busy loop sees) go into ``"machine_floor"``: when the floor itself misses a target
(``"machine_floor_meets_targets": false``), no program on this machine can meet it at that time.
Then ``--floor`` seconds of the two-process chain floor (``chain_probe``: a do-nothing sender
process busy-waiting to 1 kHz deadlines, this process receiving on the daemon's CPU, placed as
the daemon and the emulator are) go into ``"chain_floor"``: the least period jitter a host can see
from a device in another process right now (``"chain_floor_meets_jitter_target"``).
``"steal_pct"`` is each CPU's share of time the hypervisor took away meanwhile (``/proc/stat``).
``"other_threads"`` names the threads outside the bench's own processes that took the most CPU
during the daemon's run (tools/bench/cpu_census.py): placed apart on 2 vCPUs, each of their wake-ups
preempts one of ours. The jitter is what the daemon sees: the emulator's wall-clock lateness
plus the TCP hop(s) through the hub plus the daemon's wake-up, so it measures
the whole chain, and a loaded machine shows up in it first — hence the load average in the output.

Placement (``--placement``; each measured here, 2 vCPUs, README "bench loop"). **shared**
(default where SCHED_FIFO is permitted): the daemon's loop and the emulator on the same CPU (the
last), the daemon blocking on the bus at SCHED_FIFO 10 so each frame preempts the emulator at
once, the emulator at normal priority spinning the whole period so that CPU never idles (a halted
vCPU here wakes up to ~0.4 ms late about 1 % of the time); the other CPU is left to the kernel's
and the VM's own threads, which otherwise preempt one of the two spinning processes. **apart**:
the daemon's loop spinning on the last CPU and the emulator on the others, both at normal priority
(a FIFO spinner starves the kernel's own work).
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

from driver.bus.placement import APART, SHARED
from tools.bench import cpu_census
from tools.cli.children import stop_child

ROOT = Path(__file__).resolve().parents[2]


#: placement defaults, each measured on the 2-vCPU VM (README, bench loop)
PLACEMENTS = ("shared", "apart")  # the table (SHARED, APART) is driver.bus.placement's, the CLIs' too


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=30.0, metavar="S", help="seconds of loop (default 30)")
    p.add_argument("--scenario", default="3", metavar="ID",
                   help="scenario the emulator runs and the daemon renders (default 3: controller on)")
    p.add_argument("--placement", choices=PLACEMENTS, default=None,
                   help="shared: the daemon's loop and the emulator both on CPU N, the daemon blocking "
                   "on the bus at SCHED_FIFO (it preempts the spinning emulator when a frame comes), "
                   "the other CPUs left to the rest of the machine (a --hub process hub too); apart: "
                   "the daemon's loop spinning on CPU N, the emulator on the other CPUs (default: "
                   "shared where SCHED_FIFO is permitted and the daemon blocks, else apart, and the "
                   "output says why)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="P",
                   help="SCHED_FIFO priority for the daemon's loop (and a --hub process one above it); "
                   f"apart: the emulator one below (default {SHARED['rt_priority']} shared, "
                   f"{APART['rt_priority']} apart: off; 0: off)")
    p.add_argument("--cpu", type=int, default=_default_cpu(), metavar="N",
                   help="the daemon's loop's CPU; see --placement for the emulator's "
                   f"(default {_default_cpu()}: the last CPU; -1: no pinning, placement apart)")
    p.add_argument("--hub", choices=("process", "emulator"), default="emulator",
                   help="where the hub runs: inside the emulator, driven by its own thread (default: "
                        "two processes, like a device on SocketCAN), or in a third process")
    p.add_argument("--spin", type=float, default=None, metavar="S",
                   help="the daemon's loop.spin: poll instead of blocking this long before a frame is due "
                   f"(default {SHARED['spin']:g} shared, {APART['spin']:g} apart; 0: block)")
    p.add_argument("--sim-spin", type=float, default=None, metavar="S",
                   help="the emulator's --spin: poll instead of blocking this long before it computes a "
                   f"sample (default {SHARED['sim_spin']:g} shared: the whole period, so its CPU never "
                   f"idles; {APART['sim_spin']:g} apart; 0: block)")
    p.add_argument("--floor", type=float, default=5.0, metavar="S",
                   help="seconds of each machine-floor probe run first (one process, then two: "
                   "tools/bench/machine_floor.py; 0: skip)")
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


def _spawn(args: list[str], rt_priority: int = 0, cpus: set[int] | None = None) -> subprocess.Popen:
    """A ``haptics`` child at SCHED_FIFO ``rt_priority`` (0: normal priority, whatever this
    process runs at), on ``cpus`` if given."""
    from driver.bus.rt import set_fifo

    # the bench places its children itself: their own --placement stays off
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HAPTICS_PLACEMENT": "off"}

    def setup() -> None:  # runs in the child before exec; a refusal leaves it as it was
        try:
            if rt_priority:
                set_fifo(rt_priority)
            elif hasattr(os, "SCHED_OTHER"):
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, ValueError):
            pass
        if cpus:
            os.sched_setaffinity(0, cpus)

    return subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=setup if hasattr(os, "sched_setscheduler") else None)


def children(placement: str, cpu: int | None, prio: int) -> dict:
    """Where the emulator and a ``--hub process`` hub run and at what SCHED_FIFO priority (0: normal).

    shared: both on the loop's CPU, the emulator at normal priority (a FIFO spinner would starve
    the loop's CPU), the hub one above the loop (it only forwards, then blocks). apart: both off
    the loop's CPU, the emulator one below the loop, the hub one above (when the loop has FIFO)."""
    from driver.bus.rt import companion_cpus

    shared = placement == "shared"
    cpus = companion_cpus(cpu, shared)
    return {"sim_cpus": cpus, "sim_prio": 0 if shared or not prio else max(prio - 1, 1),
            "hub_cpus": cpus, "hub_prio": min(prio + 1, 99) if prio else 0}


def resolve_placement(args: argparse.Namespace, cpu: int | None) -> tuple[str, dict, str | None]:
    """(placement, its settings with the user's overrides, why the default fell back or None).

    The default is shared only with a CPU to share, SCHED_FIFO asked for and permitted, and a
    daemon that blocks (``--spin 0``): a spinning daemon at FIFO would starve the emulator on its
    CPU. Raises SystemExit naming the reason for a bad ``--cpu``/``--rt-priority`` or for an
    explicit ``--placement shared`` that cannot be had."""
    from driver.bus.rt import fifo_refusal

    if args.rt_priority is not None and not 0 <= args.rt_priority <= 99:
        raise SystemExit(f"haptics bench loop: --rt-priority must be 0..99 (0: off), got {args.rt_priority}")
    if cpu is not None and hasattr(os, "sched_getaffinity") and cpu not in os.sched_getaffinity(0):
        raise SystemExit(f"haptics bench loop: --cpu {cpu}: not one of this process's CPUs "
                         f"{sorted(os.sched_getaffinity(0))} (-1: no pinning)")
    want = args.placement
    note = None
    if want in (None, "shared"):
        prio = SHARED["rt_priority"] if args.rt_priority is None else args.rt_priority
        if cpu is None:
            why = "no CPU to share (--cpu -1 or a single CPU)"
        elif args.spin:
            why = f"the daemon must block on the shared CPU, --spin {args.spin:g} asks it to poll"
        elif not prio:
            why = None if want == "shared" else "no SCHED_FIFO for the daemon (--rt-priority 0)"
        else:
            why = fifo_refusal(prio)
        if why is None:
            want = "shared"
        elif want == "shared":
            raise SystemExit(f"haptics bench loop: --placement shared: {why}")
        else:
            want, note = "apart", f"placement apart, not shared: {why}"
    base = SHARED if want == "shared" else APART
    chosen = {k: base[k] if getattr(args, k) is None else getattr(args, k) for k in base}
    return want, chosen, note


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
    from driver.bus.transport import open_bus
    from driver.config import parse_config
    from driver.daemon import Daemon

    load_before = os.getloadavg()
    floor = None
    chain = None
    cpu = None if args.cpu is None or args.cpu < 0 else args.cpu
    placement, chosen, note = resolve_placement(args, cpu)
    if note:
        _say(f"bench loop: {note}")
    prio = chosen["rt_priority"]
    shared = placement == "shared"
    if shared and not prio:
        _say("bench loop: warning: shared placement without SCHED_FIFO: the daemon waits for the "
             "spinning emulator's time slice (measured: 7 % of frames missed)")
    kids = children(placement, cpu, prio)
    if args.floor > 0:  # the same machine, the same minute, nothing else running yet
        from tools.bench.machine_floor import chain_probe, probe

        _say(f"bench loop: machine floor, one process ({args.floor:g} s)")
        floor = probe(args.floor)
        _say(f"bench loop: machine floor, two processes ({args.floor:g} s)")
        chain = chain_probe(args.floor, cpu, shared=shared, rt_priority=prio)
    sim_timing = ["--spin", str(chosen["sim_spin"])]
    # the chain device -> hub -> daemon -> hub -> device: the hub (pure forwarding) above the daemon,
    # the emulator (which spins before each deadline) below it, so a spin never delays a cycle
    hub = None
    sim = None
    try:
        if args.hub == "process":
            hub = _spawn(["hub", "--port", "0"], kids["hub_prio"], kids["hub_cpus"])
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
                            "loop": {"status_every": 0.0, "rt_priority": prio,
                                     "spin": chosen["spin"], **({"cpu": cpu} if cpu is not None else {})}})
        hub_args = ["--start-hub"] if args.hub == "emulator" else []
        if args.hub == "emulator":  # the emulator (and its hub) first; the daemon joins it
            sim = _spawn(["sim", "--port", str(port), *hub_args, *sim_timing,
                          "--scenario", str(args.scenario),
                          "--duration", str(args.duration + 60.0), "--status-every", "1"],
                         kids["sim_prio"], kids["sim_cpus"])
            from driver.bus.hub import hub_is_listening

            end = time.monotonic() + 30.0
            while not hub_is_listening(port, timeout=0.2):
                if time.monotonic() > end or sim.poll() is not None:
                    raise RuntimeError(f"the emulator's hub did not start{stop_child(sim)}")
                time.sleep(0.05)
        bus = open_bus(interface="socketcand", port=port)
        recorders = []
        if args.log_can:  # as `haptics daemon --log-can` does it on the hub: a child process
            from tools.cli.daemon import LogProcess

            recorders.append(LogProcess(["--interface", "socketcand", "--port", str(port)], args.log_can))
        daemon = Daemon(bus, cfg, telemetry=args.telemetry, status=None, owns_bus=True,
                        recorders=recorders)  # warms up here, before the device starts
        if sim is None:
            sim = _spawn(["sim", "--port", str(port), *sim_timing, "--scenario", str(args.scenario),
                          "--duration", str(args.duration + 60.0), "--status-every", "1"],
                         kids["sim_prio"], kids["sim_cpus"])
        assert sim.stdout is not None
        for line in sim.stdout:  # measure from the emulator's steady state, not its start-up
            if line.startswith("t="):
                break
        else:
            raise RuntimeError("the emulator exited before running")
        _say(f"bench loop: daemon against the emulator ({args.duration:g} s)")
        ours = [os.getpid(), sim.pid, *([hub.pid] if hub is not None else []),
                *(r.proc.pid for r in recorders if r.proc is not None)]
        census0, t_census, ticks0 = cpu_census.snapshot(), time.monotonic(), cpu_census.cpu_ticks()
        summary = daemon.run(duration=args.duration)
        steal = cpu_census.steal_pct(ticks0, cpu_census.cpu_ticks())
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
        "placement": placement,
        **({"placement_note": note} if note else {}),
        "rt_priority": prio,
        "spin_s": chosen["spin"],
        "sim_spin_s": chosen["sim_spin"],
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
        "steal_pct": steal,
    }
    out["targets_met"] = _meets(out)
    if floor is not None:
        out["machine_floor_meets_targets"] = _meets(floor)
    if chain is not None:
        out["chain_floor_meets_jitter_target"] = _jitter_ok(chain)
    return out
