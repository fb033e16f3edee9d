"""``haptics bench bus --json PATH``: hub round trip, hub throughput and bus load.

Three processes, as in use: the hub (``haptics hub``), a peer (this module with ``--peer``) and the
bench itself, both peers on python-can's stock ``socketcand`` client with ``tcp_tune``.

- RTT: the bench sends a frame, the peer echoes it, the bench receives the echo (``--rtt-samples``,
  after a warm-up); median and p99 in µs. Measured twice: as the scheduler places the processes, and
  with all three pinned to one CPU (``--cpu``; skip with ``--no-pin``), because on this 2-vCPU VM a
  wake-up on the other CPU costs about 40 µs (raw TCP ping-pong: ~85 µs across CPUs, ~7 µs on one).
  ``hub_rtt_us_p50``/``_p99`` are the better run; ``hub_rtt_pinned_cpu`` says whether it was pinned.
- The floor: ``raw_tcp_rtt_us_p50``/``_p99``, the same ping-pong between this process and a bare
  TCP echo process (no hub, no python-can), in the same run and the same placements;
  ``hub_rtt_ratio_to_raw`` is the hub's p50 over it (the hub adds a hop each way: 2 is a relay
  that costs nothing but its hops).
- Throughput: the peer sends ``--burst`` frames back to back; frames/s from the first to the last one
  received by the bench, and how many were lost.
- Bus load: the protocol's steady-state schedule (DBC cycle times, worst-case bit stuffing) with and
  without the debug TRUTH frame, and measured on a capture: the peer plays the schedule for
  ``--capture-s`` seconds with real codec payloads, the bench records it to a .blf with python-can's
  Logger and :func:`tools.buslog.busload.measured_load_file` measures it.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

from driver import protocol as p
from driver.bus.transport import open_bus
from tools.buslog import busload

ROOT = Path(__file__).resolve().parents[2]
ECHO_ID, ECHO_REPLY_ID, BURST_CMD_ID, SCHEDULE_CMD_ID = 0x7F0, 0x7F1, 0x7F2, 0x7F3
QUIT_ID, DONE_ID, BURST_ID = 0x7F4, 0x6F4, 0x300


def add_run_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rtt-samples", type=int, default=3000, help="round trips timed (default 3000)")
    parser.add_argument("--burst", type=int, default=20000, help="frames in the throughput burst")
    parser.add_argument("--capture-s", type=float, default=1.0, help="seconds of schedule captured")
    parser.add_argument("--cpu", type=int, default=None, help="CPU for the pinned RTT run (default: last)")
    parser.add_argument("--no-pin", action="store_true", help="skip the RTT run pinned to one CPU")


# --- the peer process --------------------------------------------------------------------------


def _play_schedule(bus: can.BusABC, seconds: float) -> None:
    """Steady state on 1 ms ticks: ENCODER + BRAKE_CMD every tick, BRAKE_STATUS every 10th,
    both heartbeats every 100th."""
    ids = p.NodeIds()
    hb = p.encode_heartbeat(p.Heartbeat(p.NODE_OPERATIONAL, (0, 1, 0), 0))
    t0 = time.perf_counter()
    for k in range(int(seconds * 1000)):
        delay = t0 + k * 1e-3 - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        c = k & 0xFF
        frames = [(ids.encoder, p.encode_encoder(p.EncoderSample((k % 4096 * 4, -k % 4096 * 4, 1200), c, 0))),
                  (ids.brake_cmd, p.encode_brake_cmd(p.BrakeCommand((0.1 + (k % 100) * 1e-3, 0.2, 0.0), c)))]
        if k % 10 == 0:
            frames.append((ids.brake_status, p.encode_brake_status(p.BrakeStatus((0.1, 0.2, 0.0), 0, 0))))
        if k % 100 == 0:
            frames += [(ids.heartbeat_encoder, hb), (ids.heartbeat_brake, hb)]
        for can_id, data in frames:
            bus.send(can.Message(arbitration_id=can_id, is_extended_id=False, data=data))


def raw_echo(port: int) -> int:
    """A bare TCP echo process: the floor the hub's round trip is compared with."""
    import socket

    with socket.create_server(("127.0.0.1", port)) as ls:
        print(f"ready {ls.getsockname()[1]}", flush=True)
        conn, _ = ls.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with conn:
            while data := conn.recv(4096):
                conn.sendall(data)
    return 0


def _raw_rtt(port: int, samples: int) -> list[float]:
    import socket

    line = b"< frame 7F1 1700000000.000000 00000000 >"  # what the hub sends back, byte for byte
    with socket.create_connection(("127.0.0.1", port)) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        out = []
        for i in range(samples + 200):
            t0 = time.perf_counter_ns()
            s.sendall(line)
            got = 0
            while got < len(line):
                got += len(s.recv(4096))
            if i >= 200:
                out.append((time.perf_counter_ns() - t0) / 1e3)
    return out


def _raw_floor(samples: int, cpu: int | None) -> list[float]:
    """RTT to a bare echo child; with ``cpu``, both pinned there (as the pinned hub run is)."""
    child = subprocess.Popen([sys.executable, "-u", "-m", "tools.bench.bus", "--raw-echo", "0"], cwd=ROOT,
                             stdout=subprocess.PIPE, text=True)
    mine = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    try:
        assert child.stdout is not None
        port = int(child.stdout.readline().split()[1])
        if cpu is not None and mine is not None:
            for pid in (0, child.pid):
                os.sched_setaffinity(pid, {cpu})
        return _raw_rtt(port, samples)
    finally:
        if cpu is not None and mine is not None:
            os.sched_setaffinity(0, mine)
        child.kill()
        child.wait(timeout=5)


def peer(port: int) -> int:
    bus = open_bus(interface="socketcand", channel="vcan0", port=port)
    time.sleep(0.2)  # past the hub's join delay
    print("ready", flush=True)
    reply = can.Message(arbitration_id=ECHO_REPLY_ID, is_extended_id=False, data=b"")
    while True:
        m = bus.recv(timeout=30.0)
        if m is None or m.arbitration_id == QUIT_ID:
            break
        if m.arbitration_id == ECHO_ID:
            reply.data = m.data
            reply.dlc = m.dlc
            bus.send(reply)
        elif m.arbitration_id == BURST_CMD_ID:
            n = int.from_bytes(bytes(m.data[:4]), "little")
            for i in range(n):
                bus.send(can.Message(arbitration_id=BURST_ID, is_extended_id=False,
                                     data=i.to_bytes(4, "little")))
        elif m.arbitration_id == SCHEDULE_CMD_ID:
            _play_schedule(bus, int.from_bytes(bytes(m.data[:4]), "little") / 1000.0)
            bus.send(can.Message(arbitration_id=DONE_ID, is_extended_id=False, data=b""))
    bus.shutdown()
    return 0


# --- the bench ------------------------------------------------------------------------------------


def _start_hub() -> tuple[subprocess.Popen, int]:
    hub = subprocess.Popen([sys.executable, "-u", "-m", "tools.cli", "hub", "--port", "0",
                            "--placement", "off"], cwd=ROOT,
                           stdout=subprocess.PIPE, text=True)
    assert hub.stdout is not None
    line = hub.stdout.readline()
    m = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
    if not m:
        hub.kill()
        raise RuntimeError(f"hub did not start: {line!r}")
    return hub, int(m.group(1))


def _cmd(bus: can.BusABC, can_id: int, value: int = 0) -> None:
    bus.send(can.Message(arbitration_id=can_id, is_extended_id=False, data=value.to_bytes(4, "little")))


def _rtt(bus: can.BusABC, samples: int) -> list[float]:
    out = []
    msg = can.Message(arbitration_id=ECHO_ID, is_extended_id=False, data=bytes(4))
    for i in range(samples + 200):
        payload = (i & 0xFFFFFFFF).to_bytes(4, "little")
        msg.data = bytearray(payload)
        t0 = time.perf_counter_ns()
        bus.send(msg)
        while True:
            r = bus.recv(timeout=2.0)
            if r is None:
                raise RuntimeError(f"no echo for round trip {i}")
            if r.arbitration_id == ECHO_REPLY_ID and bytes(r.data) == payload:
                break
        if i >= 200:  # warm-up excluded
            out.append((time.perf_counter_ns() - t0) / 1e3)
    return out


def _burst(bus: can.BusABC, n: int) -> tuple[float, int]:
    _cmd(bus, BURST_CMD_ID, n)
    got, t_first, t_last = 0, None, None
    while got < n:
        m = bus.recv(timeout=2.0)
        if m is None:
            break
        if m.arbitration_id == BURST_ID:
            t_last = time.perf_counter()
            t_first = t_last if t_first is None else t_first
            got += 1
    if got < 2 or t_first is None or t_last is None:
        raise RuntimeError(f"burst: only {got} of {n} frames arrived")
    return (got - 1) / (t_last - t_first), n - got


def _capture(bus: can.BusABC, seconds: float, path: Path) -> dict:
    writer = can.Logger(str(path))
    _cmd(bus, SCHEDULE_CMD_ID, int(seconds * 1000))
    deadline = time.monotonic() + seconds + 10
    while time.monotonic() < deadline:
        m = bus.recv(timeout=2.0)
        if m is None or m.arbitration_id == DONE_ID:
            break
        writer(m)
    writer.stop()
    return busload.measured_load_file(path)


def _pinned_rtt(bus: can.BusABC, samples: int, pids: list[int],
                args: argparse.Namespace) -> tuple[int | None, list[float]]:
    """RTT with hub, peer and bench on ONE CPU: on this VM a wake-up on another CPU costs ~40 µs."""
    if not hasattr(os, "sched_setaffinity") or getattr(args, "no_pin", False):
        return None, []
    mine = os.sched_getaffinity(0)
    cpu = getattr(args, "cpu", None)
    cpu = max(mine) if cpu is None else cpu
    try:
        for pid in (0, *pids):
            os.sched_setaffinity(pid, {cpu})
        time.sleep(0.05)
        return cpu, _rtt(bus, samples)
    finally:
        os.sched_setaffinity(0, mine)


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def run(args: argparse.Namespace) -> dict:
    samples = getattr(args, "rtt_samples", 3000)
    burst = getattr(args, "burst", 20000)
    capture_s = getattr(args, "capture_s", 1.0)
    hub, port = _start_hub()
    peer_proc = subprocess.Popen([sys.executable, "-u", "-m", "tools.bench.bus", "--peer", str(port)],
                                 cwd=ROOT, stdout=subprocess.PIPE, text=True)
    bus = None
    try:
        bus = open_bus(interface="socketcand", channel="vcan0", port=port)
        assert peer_proc.stdout is not None
        if peer_proc.stdout.readline().strip() != "ready":
            raise RuntimeError("bench peer did not start")
        time.sleep(0.2)  # the bench's own client is past the join delay
        rtts = _rtt(bus, samples)
        fps, lost = _burst(bus, burst)
        with tempfile.TemporaryDirectory() as tmp:
            measured = _capture(bus, capture_s, Path(tmp) / "schedule.blf")
        pinned_cpu, rtts_pinned = _pinned_rtt(bus, samples, [hub.pid, peer_proc.pid], args)
        raw = _raw_floor(samples, None)
        raw_pinned = _raw_floor(samples, pinned_cpu) if pinned_cpu is not None else []
        _cmd(bus, QUIT_ID)
        peer_proc.wait(timeout=10)
    finally:
        if bus is not None:
            bus.shutdown()
        for proc in (peer_proc, hub):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
    steady = busload.schedule_load()
    debug = busload.schedule_load(truth=True)
    pinned_best = bool(rtts_pinned) and statistics.median(rtts_pinned) < statistics.median(rtts)
    best, raw_best = (rtts_pinned, raw_pinned) if pinned_best else (rtts, raw)
    return {
        # headline: the better of the two runs below, `hub_rtt_pinned_cpu` says which
        "hub_rtt_us_p50": round(statistics.median(best), 1),
        "hub_rtt_us_p99": round(_pct(best, 0.99), 1),
        "hub_rtt_pinned_cpu": pinned_cpu if pinned_best else None,
        # the floor in the same placement, and the hub's ratio to it
        "raw_tcp_rtt_us_p50": round(statistics.median(raw_best), 1),
        "raw_tcp_rtt_us_p99": round(_pct(raw_best, 0.99), 1),
        "hub_rtt_ratio_to_raw": round(statistics.median(best) / statistics.median(raw_best), 2),
        "raw_tcp_rtt_us_p50_unpinned": round(statistics.median(raw), 1),
        "raw_tcp_rtt_us_p50_one_cpu": round(statistics.median(raw_pinned), 1) if raw_pinned else None,
        "hub_rtt_us_p50_unpinned": round(statistics.median(rtts), 1),
        "hub_rtt_us_p99_unpinned": round(_pct(rtts, 0.99), 1),
        "hub_rtt_us_max_unpinned": round(max(rtts), 1),
        "hub_rtt_us_p50_one_cpu": round(statistics.median(rtts_pinned), 1) if rtts_pinned else None,
        "hub_rtt_us_p99_one_cpu": round(_pct(rtts_pinned, 0.99), 1) if rtts_pinned else None,
        "hub_rtt_samples": len(rtts),
        "hub_frames_per_s": round(fps),
        "hub_burst_frames": burst,
        "hub_burst_lost": lost,
        "bus_load_pct": round(steady["load_pct_worst"], 2),
        "bus_load_pct_unstuffed": round(steady["load_pct_unstuffed"], 2),
        "bus_load_pct_with_truth": round(debug["load_pct_worst"], 2),
        "bus_load_limit_pct": busload.LOAD_LIMIT_PCT,
        "bus_frames_per_s_schedule": steady["frames_per_s"],
        "bus_load_measured_pct_worst": round(measured["load_pct_worst"], 2),
        "bus_load_measured_pct_exact": round(measured["load_pct_exact"], 2),
        "bus_measured_frames_per_s": round(measured["frames_per_s"], 1),
        "bus_measured_capture_s": round(measured["duration_s"], 3),
        "bitrate": busload.BITRATE,
    }


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--peer":
        sys.exit(peer(int(sys.argv[2])))
    if len(sys.argv) == 3 and sys.argv[1] == "--raw-echo":
        sys.exit(raw_echo(int(sys.argv[2])))
    print("usage: haptics bench bus --json PATH", file=sys.stderr)
    sys.exit(2)
