"""``haptics bench faults``: the fault campaign of issue 6, every item measured and reported.

JSON (``--json PATH``; figures with ``--plots DIR``, tools/bench/faults_figures.py)::

    {"loss": [{"rate", "mean_direction_error_deg", ...}], "kill_to_zero_ms", "reboot_resync_ms",
     "fuzzed_frames", "crashes": 0, + the details of each item}

Items (all with the emulator's own fault injector, firmware_sim/faults.py, seeded):

* **loss** — S2 through the bus, lockstep (in-process ``virtual``), random frame loss in BOTH
  directions (the device drops frames it sends and frames it receives) at 0, 1, 5 and 10 %; the
  daemon's mean direction error (Table 3's, on the samples it controlled) per rate.
  *Lockstep with lost frames*: a lockstep device waits for the host's answer to each sample, and a
  frame the link lost never gets one. :class:`LinkAwareLockstep` lets the device learn from its
  injector that the sample's ENCODER frame or the host's command was lost and advance at once —
  what a lockstep timeout does, without waiting it out — so a run is deterministic (same seed, same
  numbers) and as fast as a clean one. The daemon's stale timer is off in lockstep (device time does
  not follow the wall clock); the link is clean while the device boots (first 20 ms), because a lost
  boot heartbeat only delays the start-up, which lockstep cannot show.
* **duplicates and delay spikes** — real time, device in another process (hub), daemon here:
  duplicated frames both ways and delay spikes (every frame a link carries during a window is held
  ``delay`` s: bus-off/retransmit bursts) on each link. Checked against independent accounts: the
  host's stale-frame count against the device's send log (sequence numbers, not the 8-bit window),
  every duplicated command rejected, and no command applied twice (each accepted frame is mapped to
  the daemon's send log).
* **SIGKILL** — ``haptics daemon`` in a subprocess controlling the device (another process) while
  the brakes are on; killed; the device's own log gives the time from the kill (and from the last
  command it accepted) to the first sample with zero coil drive currents (the 5 ms watchdog).
* **reboot** — a scheduled reboot of both nodes in real time: the daemon notices (BOOT heartbeats,
  the encoder's restart), and the time from the reboot to the first command the device accepts that
  answers a sample sent after the reboot (the brake node ignores commands while it boots: 10 ms).
* **fuzz** — 10⁵ random frames (random DLC and data on every ID the daemon listens to, plus other
  IDs, extended, remote and error frames) into the daemon's frame handler directly, each expected
  outcome computed here from the DBC's rules; and frames through the bus while the daemon runs
  lockstep against the emulator. Crashes = exceptions out of the handler or the daemon.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np

from driver.protocol import (
    DLC_BRAKE_STATUS,
    DLC_ENCODER,
    DLC_HEARTBEAT,
    DLC_TRUTH,
    NODE_FAULT,
    WATCHDOG_EXPIRED,
    NodeIds,
)
from firmware_sim.clock import LockstepClock
from firmware_sim.faults import FaultConfig, FaultInjector, LinkFaults, RebootFaults

ROOT = Path(__file__).resolve().parents[2]
IDS = NodeIds()
RATES = (0.0, 0.01, 0.05, 0.10)
VERDICTS = ("ok", "ignored", "dlc", "checksum", "range", "stale")
_V = {v: i for i, v in enumerate(VERDICTS)}
_chan = itertools.count()
pc = time.perf_counter_ns


# ---------------------------------------------------------------------------------------------------
# the device side: an injector that also reports, a lockstep clock that listens to it, probes
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Spike:
    """Every frame ``link`` ("tx": the device's, "rx": the host's) carries in [start, start+length)
    [s of device time] is held ``delay`` s more."""

    link: str
    start: float
    length: float
    delay: float


class CampaignInjector(FaultInjector):
    """The emulator's FaultInjector plus: a clean start, delay spikes, and flags for the clock.

    ``encoder_lost`` / ``command_lost`` are set when the link drops (or holds) this sample's ENCODER
    frame or the host's BRAKE_CMD; :class:`LinkAwareLockstep` reads and clears them. Frames before
    ``clean_until`` [s] pass untouched (no random draw)."""

    def __init__(self, cfg: FaultConfig, ids: NodeIds = IDS, clean_until: float = 0.0,
                 spikes: Sequence[Spike] = ()) -> None:
        super().__init__(cfg)
        for s in spikes:
            if s.link not in ("tx", "rx"):
                raise ValueError(f"spike link must be 'tx' or 'rx', got {s.link!r}")
            base = cfg.tx if s.link == "tx" else cfg.rx
            if not base.active:  # the emulator only calls the injector on an active link
                raise ValueError(f"a spike on '{s.link}' needs another fault on that link (e.g. duplicate)")
        self.ids = ids
        self.clean_until = float(clean_until)
        self.spikes = tuple(spikes)
        self._base = {"tx": cfg.tx, "rx": cfg.rx}
        self.encoder_lost = self.command_lost = False
        self.spiked = {"tx": 0, "rx": 0}  # frames held by a spike
        # per link and CAN ID: frames dropped, frames duplicated; device times of dropped ENCODER frames
        self.dropped_ids: dict[str, Counter] = {"tx": Counter(), "rx": Counter()}
        self.duplicated_ids: dict[str, Counter] = {"tx": Counter(), "rx": Counter()}
        self.encoder_dropped_at: list[float] = []

    def _spike(self, link: str, now: float) -> float:
        return sum(s.delay for s in self.spikes if s.link == link and s.start <= now < s.start + s.length)

    def _push(self, name: str, msg: can.Message, now: float) -> list[can.Message]:
        link = self.tx if name == "tx" else self.rx
        extra = self._spike(name, now) if self.spikes else 0.0
        if extra:
            link.cfg = replace(self._base[name], delay=self._base[name].delay + extra)
            self.spiked[name] += 1
        st = link.stats
        dropped, duplicated = st.dropped, st.duplicated
        try:
            out = link.push(msg, now)
        finally:
            link.cfg = self._base[name]
        if st.dropped != dropped:
            self.dropped_ids[name][msg.arbitration_id] += 1
            if msg.arbitration_id == self.ids.encoder:
                self.encoder_dropped_at.append(now)
        if st.duplicated != duplicated:
            self.duplicated_ids[name][msg.arbitration_id] += 1
        return out

    def outgoing(self, msg: can.Message, now: float) -> list[can.Message]:
        if now < self.clean_until:
            return [msg]
        out = self._push("tx", msg, now)
        enc = self.ids.encoder
        if msg.arbitration_id == enc and not any(m.arbitration_id == enc for m in out):
            self.encoder_lost = True
        return out

    def incoming(self, msg: can.Message, now: float) -> list[can.Message]:
        if now < self.clean_until:
            return [msg]
        out = self._push("rx", msg, now)
        if msg.arbitration_id == self.ids.brake_cmd and not out:
            self.command_lost = True
        return out

    def stats(self) -> dict:
        return {**super().stats(), "spiked": dict(self.spiked)}


class LinkAwareLockstep(LockstepClock):
    """Lockstep that advances at once when its injector lost the sample's ENCODER frame or the host's
    answer (no answer can come), else on the host's command; ``timeout`` is only a safety net."""

    def __init__(self, injector: CampaignInjector, timeout: float = 30.0, slice_s: float = 2e-4) -> None:
        super().__init__(timeout)
        self.injector = injector
        self.slice = slice_s
        self.skipped = 0  # samples advanced because the link lost the frame or its answer

    def wait(self, poll) -> float:
        self.stats.cycles += 1
        inj = self.injector
        end = time.perf_counter() + self.timeout
        try:
            while True:
                if inj.encoder_lost or inj.command_lost:
                    self.skipped += 1
                    return 0.0
                left = end - time.perf_counter()
                if poll(min(max(left, 0.0), self.slice)):
                    return 0.0
                if left <= 0:
                    self.stats.timeouts += 1
                    return 0.0
        finally:
            inj.encoder_lost = inj.command_lost = False


class ProbeBus:
    """A python-can bus that logs each frame it sends: (perf_counter_ns, ID, data, *extra())."""

    def __init__(self, bus: can.BusABC, extra: Callable[[], tuple] | None = None) -> None:
        self._bus = bus
        self.extra = extra
        self.sent: list[tuple] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        t = pc()
        self._bus.send(msg, timeout)
        self.sent.append((t, msg.arbitration_id, bytes(msg.data), *(self.extra() if self.extra else ())))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self._bus.recv(timeout)

    def shutdown(self) -> None:
        self._bus.shutdown()

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


class DeviceProbe:
    """Logs of one emulator (wrapping its nodes' public methods): brake samples, frames the brake node
    got (after the link faults) with their verdicts, reboots. Times are ``perf_counter_ns`` (CLOCK_
    MONOTONIC: comparable across processes)."""

    def __init__(self, emu, live: tuple | None = None) -> None:
        self.ticks: list[tuple] = []  # (ns, device sample, c0, c1, c2, watchdog, node state)
        self.rx: list[tuple] = []  # (ns, device sample, verdict index, data)
        self.reboots: list[tuple] = []  # (ns, device sample, node)
        b, e = emu.brake, emu.encoder
        tick, handle, b_reboot, e_reboot = b.tick, b.handle_frame, b.reboot, e.reboot

        def tick_w(dt: float):
            out = tick(dt)
            c = out[0]
            self.ticks.append((pc(), emu.k, c[0], c[1], c[2], b.watchdog, b.state))
            if live is not None:
                live[1].value = max(c)
            return out

        def handle_w(aid, data, is_remote=False, is_extended=False):
            v = handle(aid, data, is_remote, is_extended)
            if v != "other":
                self.rx.append((pc(), emu.k, _V[v], bytes(data)))
                if live is not None and v == "ok":
                    live[0].value = max(b.setpoint)
            return v

        def reboot_w(node: str, fn):
            def w():
                self.reboots.append((pc(), emu.k, node))
                fn()
            return w

        b.tick, b.handle_frame = tick_w, handle_w
        b.reboot, e.reboot = reboot_w("brake", b_reboot), reboot_w("encoder", e_reboot)

    def as_dict(self) -> dict:
        return {"ticks": np.array(self.ticks, dtype=float).reshape(-1, 7),
                "rx": self.rx, "reboots": self.reboots}


def _device_process(conn, go, stop, live, port: int, scenario, faults: FaultConfig | None, spikes: tuple,
                    duration: float, boot_samples: int) -> None:
    """Child process: the emulator in real time on the hub, probed; sends its logs back at the end."""
    from driver.bus.transport import open_bus
    from firmware_sim.emulator import Emulator

    bus = ProbeBus(open_bus(interface="socketcand", port=port))
    try:
        emu = Emulator(bus, scenario, clock="realtime", boot_samples=boot_samples)
        if faults is not None:
            emu.faults = CampaignInjector(faults, emu.ids, spikes=spikes)
        probe = DeviceProbe(emu, live)
        conn.send("ready")
        if not go.wait(60.0):
            raise TimeoutError("no go from the bench")
        emu.start(duration)
        while emu.running and not stop.is_set():
            stop.wait(0.02)
        emu.stop()
        conn.send({**probe.as_dict(), "sent": bus.sent, "stats": emu.stats(),
                   "thread_error": None if emu.thread_error is None else repr(emu.thread_error),
                   "error": None if emu.error is None else str(emu.error)})
    except BaseException as err:  # the bench must hear about it, not hang
        conn.send({"exception": repr(err)})
        raise
    finally:
        bus.shutdown()


class Device:
    """The probed emulator in a child process (real time, on the hub): start(), go(), result()."""

    def __init__(self, port: int, scenario, faults: FaultConfig | None = None, spikes: tuple = (),
                 duration: float = 2.0, boot_samples: int = 10) -> None:
        ctx = mp.get_context("spawn")  # no fork of a threaded parent
        self._conn, child = ctx.Pipe()
        self._go, self._stop = ctx.Event(), ctx.Event()
        self.live = ctx.Value("d", 0.0)  # largest setpoint of the last accepted command [A]
        self.live_current = ctx.Value("d", 0.0)  # largest drive current of the last brake sample [A]
        self.proc = ctx.Process(target=_device_process, name="device", daemon=True,
                                args=(child, self._go, self._stop, (self.live, self.live_current), port,
                                      scenario, faults, tuple(spikes), duration, boot_samples))
        self.duration = duration

    def start(self, timeout: float = 60.0) -> Device:
        self.proc.start()
        if not self._conn.poll(timeout):
            raise RuntimeError("the device process did not start")
        msg = self._conn.recv()
        if msg != "ready":
            raise RuntimeError(f"the device process failed: {msg}")
        return self

    def go(self) -> None:
        self._go.set()

    def stop(self) -> None:
        """End the run now (else it ends after ``duration``); result() then has the logs."""
        self._stop.set()

    def result(self, timeout: float | None = None) -> dict:
        timeout = self.duration + 60.0 if timeout is None else timeout
        if not self._conn.poll(timeout):
            raise RuntimeError("the device process sent no result")
        out = self._conn.recv()
        self.proc.join(10.0)
        if "exception" in out:
            raise RuntimeError(f"the device process failed: {out['exception']}")
        return out

    def close(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)


def _spawn(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


class HubProcess:
    """``haptics hub --port 0`` in a subprocess (its forwarding never competes with our GIL)."""

    def __init__(self) -> None:
        self.proc = _spawn("hub", "--port", "0")
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        m = re.search(r"127\.0\.0\.1:(\d+)", line)
        if not m:
            self.stop()
            raise RuntimeError(f"hub did not start: {line!r}")
        self.port = int(m.group(1))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate()

    def __enter__(self) -> HubProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


# ---------------------------------------------------------------------------------------------------
# loss
# ---------------------------------------------------------------------------------------------------
def _virtual_pair() -> tuple[can.BusABC, can.BusABC]:
    name = f"faults-{os.getpid()}-{next(_chan)}"
    return can.Bus(interface="virtual", channel=name), can.Bus(interface="virtual", channel=name)


def _stop_when(emu, daemon, margin: float = 0.05) -> threading.Thread:
    """Stop the daemon once the emulator's run has ended (and its last frame was answered)."""
    def watch() -> None:
        emu.wait()
        time.sleep(margin)
        daemon.stop()

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    return th


def run_loss(rate: float, seed: int = 1, scenario: int = 2, observer: str = "momentum",
             duration: float | None = None) -> dict:
    """S2 (by default) in lockstep with ``rate`` loss each way; the daemon's Table 3 numbers."""
    from driver.config import parse_config
    from driver.daemon import Daemon
    from estimator.scenario import paper_scenarios
    from estimator.sensing import Sensing
    from firmware_sim.emulator import Emulator

    scn = paper_scenarios()[scenario]
    duration = scn.duration if duration is None else duration
    sensing = Sensing("encoder_kalman", encoder_bits=14)
    cfg = FaultConfig(seed=seed, tx=LinkFaults(drop=rate), rx=LinkFaults(drop=rate))
    inj = CampaignInjector(cfg, IDS, clean_until=0.02)
    clock = LinkAwareLockstep(inj)
    dev, host = _virtual_pair()
    try:
        emu = Emulator(dev, scn, clock=clock, encoder_bits=sensing.encoder_bits,
                       encoder_offsets=sensing.offsets_rad)
        emu.faults = inj
        dcfg = parse_config({
            "scene": {"type": "profile", "scenario": scenario}, "observer": {"kind": observer},
            "velocity": {"filter": "kalman"}, "device": {"encoder_bits": sensing.encoder_bits},
            # lockstep: device time is not wall time, so no stale timer; the timer only wakes the loop
            "loop": {"stale_limit": 30.0, "frame_timeout": 0.05, "status_every": 0.0}})
        daemon = Daemon(host, dcfg, status=None)
        wall = time.perf_counter()
        emu.start(duration)
        _stop_when(emu, daemon)
        summary = daemon.run()
        emu.stop()
        wall = time.perf_counter() - wall
    finally:
        dev.shutdown()
        host.shutdown()
    tel, truth = daemon.telemetry(), emu.truth()
    n = len(truth["t"])
    k = tel["k"].astype(int)
    keep = k < n  # the last frame's sample has no truth row yet
    if len(k) == 0 or tel["counter"][0] != 0:
        raise RuntimeError("the daemon missed the device's first sample (the clean start should prevent it)")
    # the daemon's sample count follows the device across lost frames: its counter is k mod 256
    k_consistent = bool(np.all((k & 0xFF) == tel["counter"].astype(int)))
    kk = k[keep]
    F_true, F_hat = truth["F_user"][kk], tel["F_hat"][keep]
    t = kk * scn.dt
    m = _table3(scn, t, F_true, F_hat)
    st = inj.stats()
    return {
        "rate": rate, "seed": seed, "scenario": scenario, "observer": observer,
        "mean_direction_error_deg": m["mean_direction_error_deg"],
        "max_direction_error_deg": m["max_direction_error_deg"],
        "mean_magnitude_error_pct": m["mean_magnitude_error_pct"],
        "samples_device": n, "samples_controlled": int(keep.sum()), "metric_samples": m["samples"],
        "encoder_frames_dropped": sum(1 for t in inj.encoder_dropped_at if round(t / scn.dt) < n),
        "commands_dropped": inj.dropped_ids["rx"][IDS.brake_cmd],
        "tx_dropped": st["tx"]["dropped"], "tx_frames": st["tx"]["frames"],
        "rx_dropped": st["rx"]["dropped"], "rx_frames": st["rx"]["frames"],
        "skipped_samples": clock.skipped, "lockstep_timeouts": clock.stats.timeouts,
        "missed_frames": summary["missed_frames"], "stale_events": summary["stale_events"],
        "step_errors": summary["step_errors"], "watchdog_trips": emu.brake.trips,
        "k_follows_counter": k_consistent,
        "crashed": emu.thread_error is not None or emu.error is not None,
        "wall_s": wall,
        "_t": t, "_F_true": F_true, "_F_hat": F_hat,
    }


def offline_reference(scenario: int = 2, observer: str = "momentum") -> dict:
    """The offline runner's Table 3 numbers with the same sensing (no bus, no loss)."""
    from estimator.scenario import paper_scenarios
    from estimator.sensing import Sensing
    from firmware_sim.offline import run_scenario

    scn = paper_scenarios()[scenario]
    r = run_scenario(scn, observer, sensing=Sensing("encoder_kalman", encoder_bits=14))
    return _table3(scn, r.t, r.F_true, r.F_hat)


def _table3(scn, t: np.ndarray, F_true: np.ndarray, F_hat: np.ndarray) -> dict:
    """Table 3's numbers as ``haptics report`` gives them (all valid samples, edges included)."""
    from estimator.metrics import table3

    return table3(t, F_true, F_hat)


# ---------------------------------------------------------------------------------------------------
# duplicates and delay spikes (real time)
# ---------------------------------------------------------------------------------------------------
def _daemon_probe(daemon) -> Callable[[], tuple]:
    """What a sent command answers: the client's encoder sample (counter, arrival ns)."""
    c = daemon.client
    return lambda: (c.counter if c.counter is not None else -1, c.arrival_ns)


def _probed_daemon(port: int, scenario: int):
    """(ProbeBus, Daemon) on the hub at ``port`` rendering ``scenario``, its sends probed."""
    from driver.bus.transport import open_bus
    from driver.config import parse_config
    from driver.daemon import Daemon

    dcfg = parse_config({"scene": {"type": "profile", "scenario": scenario},
                         "loop": {"status_every": 0.0}, "device": {"heartbeat_timeout": 10.0}})
    bus = ProbeBus(open_bus(interface="socketcand", port=port))
    daemon = Daemon(bus, dcfg, status=None, owns_bus=True)
    bus.extra = _daemon_probe(daemon)
    return bus, daemon


def _latest_before(times: np.ndarray, t: int) -> int:
    """Index of the last entry of sorted ``times`` at or before ``t`` (−1: none)."""
    return int(np.searchsorted(times, t, side="right")) - 1


def map_commands(node_rx: list[tuple], host_sent: list[tuple]) -> list[int]:
    """For each frame the brake node got: the host's send number of that frame (bytes equal, the
    latest such send before it was received), −1 if the host never sent it."""
    by_data: dict[bytes, list[tuple[int, int]]] = {}
    for i, (t, aid, data, *_) in enumerate(host_sent):
        if aid == IDS.brake_cmd:
            by_data.setdefault(data, []).append((t, i))
    out = []
    for t, _k, _v, data in node_rx:
        sends = by_data.get(data, [])
        j = _latest_before(np.array([s[0] for s in sends], dtype=np.int64), t) if sends else -1
        out.append(sends[j][1] if j >= 0 else -1)
    return out


def stale_by_sequence(seq: Sequence[int], resets: Sequence[bool] | None = None) -> list[bool]:
    """Frames (in arrival order) whose sequence number is not ahead of every earlier one (since the
    last ``resets[i]``: the receiver forgot its history just before frame i)."""
    best, out = -1, []
    for i, s in enumerate(seq):
        if resets is not None and resets[i]:
            best = -1
        out.append(s <= best)
        best = max(best, s)
    return out


def expiries_before(ticks: np.ndarray, rx: list[tuple]) -> list[bool]:
    """Per frame the brake node got: did its watchdog expire (it then forgets the counter) since the
    previous frame? From the node's own sample log, in its own time order."""
    t = ticks[:, 0]
    wd = ticks[:, 5]
    starts = t[1:][(wd[1:] == WATCHDOG_EXPIRED) & (wd[:-1] != WATCHDOG_EXPIRED)]
    out, prev = [], -1.0
    for r in rx:
        out.append(bool(np.any((starts > prev) & (starts < r[0]))))
        prev = r[0]
    return out


def encoder_sequence(device_sent: list[tuple]) -> list[int]:
    """Device sample number of each ENCODER frame the device put on the bus, in bus order,
    unwrapped from the 8-bit counter against the newest sample so far (frames are never more
    than 127 samples late here)."""
    out, newest = [], None
    for _t, aid, data, *_ in device_sent:
        if aid != IDS.encoder:
            continue
        c = data[6]
        if newest is None:
            s = c
        else:
            d = (c - newest) & 0xFF
            s = newest + d if d < 128 else newest + d - 256
        out.append(s)
        newest = s if newest is None else max(newest, s)
    return out


def run_dup_delay(duration: float = 3.0, duplicate: float = 0.02, seed: int = 3,
                  spikes: Sequence[Spike] | None = None, scenario: int = 3) -> dict:
    """Real time: duplicates both ways + delay spikes on each link; counted and checked."""

    if spikes is None:  # one short (below the stale limit) and one long spike per link
        spikes = (Spike("tx", 0.8, 0.004, 0.006), Spike("rx", 1.3, 0.004, 0.006),
                  Spike("tx", 1.8, 0.030, 0.040), Spike("rx", 2.3, 0.030, 0.040))
    cfg = FaultConfig(seed=seed, tx=LinkFaults(duplicate=duplicate), rx=LinkFaults(duplicate=duplicate))
    with HubProcess() as hub:
        bus, daemon = _probed_daemon(hub.port, scenario)
        dev = Device(hub.port, scenario, cfg, tuple(spikes), duration).start()
        try:
            dev.go()
            summary = daemon.run(duration=duration - 0.05)
            res = dev.result()
        finally:
            dev.close()
    c = summary["client"]
    # host side: the frames it got are the first ones of the device's send log (the hub keeps the
    # order and loses nothing; the device ran a little longer than the daemon)
    enc_seq = encoder_sequence(res["sent"])[:c["encoder_frames"]]
    host_stale_expected = sum(stale_by_sequence(enc_seq))
    dup_enc = len(enc_seq) - len(set(enc_seq))
    # device side: every frame the brake node got, mapped to the daemon's sends; an expired
    # watchdog forgets the counter history (firmware_sim/brake_node.py), so the rule restarts there
    seq = map_commands(res["rx"], bus.sent)
    verdict = [VERDICTS[v] for _, _, v, _ in res["rx"]]
    unknown = sum(s < 0 for s in seq)
    late = stale_by_sequence(seq, expiries_before(res["ticks"], res["rx"]))
    accepted = [s for s, v in zip(seq, verdict, strict=True) if v == "ok"]
    applied_twice = len(accepted) - len(set(accepted))
    out_of_order = sum(b <= a for a, b in itertools.pairwise(accepted))
    # a copy of a command arrives right after the original: it must never be accepted
    copies = [i for i in range(1, len(seq)) if seq[i] == seq[i - 1] and seq[i] >= 0]
    copies_accepted = sum(verdict[i] == "ok" for i in copies)
    node_stale_expected = sum(v != "ignored" and s for s, v in zip(late, verdict, strict=True))
    st = res["stats"]
    return {
        "duration_s": duration, "duplicate": duplicate, "seed": seed,
        "spikes": [s.__dict__ for s in spikes],
        "cycles": summary["cycles"],
        "injected": res["stats"]["faults"],
        "host_encoder_frames": c["encoder_frames"], "device_encoder_frames_sent": len(enc_seq),
        "host_stale_frames": c["stale_frames"], "host_stale_expected": host_stale_expected,
        "host_duplicate_encoder_frames": dup_enc, "host_resyncs": c["resyncs"],
        "stale_events": summary["stale_events"], "period_jitter_us": summary["period_jitter_us"],
        "node_frames": len(seq), "node_unknown_frames": unknown,
        "node_rejected_stale": st["brake"]["rejected_stale"], "node_stale_expected": node_stale_expected,
        "node_duplicate_copies": len(copies), "duplicate_copies_accepted": copies_accepted,
        "commands_applied_twice": applied_twice, "accepted_out_of_order": out_of_order,
        "node_accepted": st["brake"]["accepted"], "watchdog_trips": st["brake"]["watchdog_trips"],
        "crashed": res["thread_error"] is not None or res["error"] is not None,
        "_enc_seq": enc_seq, "_enc_t": [t for t, aid, *_ in res["sent"] if aid == IDS.encoder],
    }


# ---------------------------------------------------------------------------------------------------
# SIGKILL
# ---------------------------------------------------------------------------------------------------
def _wait_line(proc: subprocess.Popen, lines: list[str], text: str, count: int, timeout: float) -> None:
    end = time.monotonic() + timeout
    while sum(text in x for x in lines) < count:
        if proc.poll() is not None or time.monotonic() > end:
            raise RuntimeError(f"no {count}× {text!r} from the daemon:\n" + "\n".join(lines))
        time.sleep(0.01)


def _kill_once(port: int, dev: Device, cfg: Path, settle: float, min_current: float) -> dict:
    """Start ``haptics daemon``, let it brake, SIGKILL it while the coils are driven; times (ns)."""
    daemon = _spawn("daemon", "--port", str(port), "--config", str(cfg))
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(x.rstrip("\n") for x in daemon.stdout), daemon=True)
    reader.start()
    try:
        _wait_line(daemon, lines, " running ", 2, 60.0)
        time.sleep(settle)
        end = time.monotonic() + 10.0
        # brakes on, and the node applying a fresh command: a kill that tests something
        while not (dev.live.value >= min_current and dev.live_current.value >= min_current) \
                and time.monotonic() < end:
            time.sleep(0.0002)
        t_kill = pc()
        os.kill(daemon.pid, signal.SIGKILL)
        daemon.wait(10)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait(10)
    return {"t_kill": t_kill, "returncode": daemon.returncode}


def kill_timing(ticks: np.ndarray, rx: list[tuple], t_kill: int, t_end: int | None = None) -> dict:
    """From the device's logs, for a kill at ``t_kill`` (window up to ``t_end``): when the drive
    currents became zero for good (until a next daemon's first command), and when (and how many
    samples after the last command it applied) the node's watchdog expired."""
    t_end = np.iinfo(np.int64).max if t_end is None else t_end
    tk = ticks[:, 0]
    before = np.flatnonzero(tk < t_kill)
    cur_at_kill = float(np.max(ticks[before[-1], 2:5])) if len(before) else 0.0
    win = np.flatnonzero((tk >= t_kill) & (tk < t_end))
    trip = win[ticks[win, 5] == WATCHDOG_EXPIRED]
    if not len(win) or not len(trip):
        return {"valid": False, "current_at_kill_A": cur_at_kill, "watchdog_tripped": False}
    t_trip = int(tk[trip[0]])
    recover = [r[0] for r in rx if r[2] == _V["ok"] and r[0] > t_trip]  # the next daemon's commands
    if recover:
        win = win[tk[win] < recover[0]]
    on = win[np.any(ticks[win, 2:5] != 0.0, axis=1)]
    zero_row = int(win[0]) if not len(on) else int(on[-1]) + 1  # zero from here to the window's end
    t_zero = int(tk[zero_row])
    oks = [r for r in rx if r[2] == _V["ok"] and r[0] < t_trip]
    last = oks[-1]  # the last command the node applied before its watchdog expired
    return {
        "valid": cur_at_kill > 0.0,  # the brakes were on when the daemon died
        "kill_to_zero_ms": (t_zero - t_kill) / 1e6,
        "zeroed_by": "watchdog" if zero_row == int(trip[0]) else "a zero command in flight",
        "kill_to_watchdog_ms": (t_trip - t_kill) / 1e6,
        "last_command_to_watchdog_ms": (t_trip - last[0]) / 1e6,
        "samples_last_command_to_watchdog": int(ticks[trip[0], 1]) - int(last[1]),
        "commands_after_kill": sum(1 for r in oks if r[0] > t_kill),
        "current_at_kill_A": cur_at_kill,
        "watchdog_tripped": True,
        "fault_heartbeat_state": bool(ticks[trip[0], 6] == NODE_FAULT),
        "_t_kill": t_kill, "_t_zero": t_zero, "_t_last": last[0],
    }


def run_kill(repeats: int = 1, settle: float = 0.5, scenario: int = 2, min_current: float = 0.005,
             b: float = 40.0) -> dict:
    """``haptics daemon`` (a subprocess) brakes the moving handle (viscous scene, S2's hand) of a
    device in another process; SIGKILL while the coils are driven; the device's logs time the
    drive currents to zero. ``repeats`` daemons one after the other on the same device."""
    with tempfile.TemporaryDirectory() as tmp, HubProcess() as hub:
        cfg = Path(tmp) / "d.toml"
        cfg.write_text(f'[scene]\ntype = "viscous"\nb = {b}\n[loop]\nstatus_every = 0.2\n'
                       '[device]\nheartbeat_timeout = 30.0\n')
        dev = Device(hub.port, scenario, duration=600.0).start()
        kills = []
        try:
            dev.go()
            for _ in range(repeats):
                kills.append(_kill_once(hub.port, dev, cfg, settle, min_current))
                time.sleep(0.1)  # the watchdog's trip and a few samples after it
            dev.stop()
            res = dev.result()
        finally:
            dev.close()
    ticks, rx = res["ticks"], res["rx"]
    runs = []
    for i, k in enumerate(kills):
        t_end = kills[i + 1]["t_kill"] if i + 1 < len(kills) else None
        runs.append({**kill_timing(ticks, rx, k["t_kill"], t_end), "daemon_returncode": k["returncode"]})
    valid = [r for r in runs if r["valid"]]
    ms = [r["kill_to_zero_ms"] for r in valid]
    return {
        "kill_to_zero_ms": max(ms) if ms else None,  # the worst of the valid kills
        "kill_to_zero_ms_all": ms,
        "last_command_to_watchdog_ms_all": [r["last_command_to_watchdog_ms"] for r in valid],
        "samples_last_command_to_watchdog_all": [r["samples_last_command_to_watchdog"] for r in valid],
        "valid_kills": len(valid), "kills": len(runs),
        "runs": [{k: v for k, v in r.items() if not k.startswith("_")} for r in runs],
        "device_crashed": res["thread_error"] is not None or res["error"] is not None,
        "_ticks": ticks, "_runs": runs,
    }


# ---------------------------------------------------------------------------------------------------
# reboot (real time)
# ---------------------------------------------------------------------------------------------------
def answered_post_reboot(host_sent: list[tuple], device_sent: list[tuple], t_reboot: int) -> list[bool]:
    """Per host send: does it answer an encoder sample the device sent after ``t_reboot``? (The
    sample is the device's send of that counter latest before the host received it.)"""
    enc = [(t, data[6]) for t, aid, data, *_ in device_sent if aid == IDS.encoder]
    by_counter: dict[int, list[int]] = {}
    for t, c in enc:
        by_counter.setdefault(c, []).append(t)
    arrays = {c: np.array(ts, dtype=np.int64) for c, ts in by_counter.items()}
    out = []
    for _t, aid, _data, counter, arrival in host_sent:
        ts = arrays.get(counter)
        if aid != IDS.brake_cmd or ts is None:
            out.append(False)
            continue
        j = _latest_before(ts, arrival)
        out.append(j >= 0 and ts[j] >= t_reboot)
    return out


def run_reboot(at: float = 1.0, node: str = "both", duration: float = 2.0, scenario: int = 3) -> dict:
    """A reboot of ``node`` at ``at`` s; the daemon's noticing and resynchronisation, timed."""
    from driver.telemetry import FLAG_RESYNC

    cfg = FaultConfig(reboot=RebootFaults(at=(at,), node=node))
    with HubProcess() as hub:
        bus, daemon = _probed_daemon(hub.port, scenario)
        dev = Device(hub.port, scenario, cfg, (), duration).start()
        try:
            dev.go()
            summary = daemon.run(duration=duration - 0.05)
            res = dev.result()
        finally:
            dev.close()
    if not res["reboots"]:
        raise RuntimeError("the device did not reboot")
    t_r, k_r = res["reboots"][0][0], res["reboots"][0][1]
    post = answered_post_reboot(bus.sent, res["sent"], t_r)
    first_answer = next((bus.sent[i][0] for i, p in enumerate(post) if p), None)
    seq = map_commands(res["rx"], bus.sent)
    ok = [(r[0], r[1]) for r, s in zip(res["rx"], seq, strict=True)
          if r[2] == _V["ok"] and r[0] >= t_r and s >= 0 and post[s]]
    if not ok:
        raise RuntimeError("no command answering a post-reboot sample was accepted")
    t_ok, k_ok = ok[0]
    tel = daemon.telemetry()
    resync_rows = int(np.sum((tel["flags"].astype(int) & FLAG_RESYNC) != 0))
    ignored = sum(1 for r in res["rx"] if r[2] == _V["ignored"] and r[0] >= t_r)
    return {
        "node": node, "at_s": at,
        "reboot_resync_ms": (t_ok - t_r) / 1e6,
        "reboot_resync_samples": int(k_ok - k_r),
        "reboot_to_first_answer_ms": None if first_answer is None else (first_answer - t_r) / 1e6,
        "reboots_noticed": summary["reboots_noticed"], "client_resyncs": summary["client"]["resyncs"],
        "telemetry_resync_rows": resync_rows, "commands_ignored_while_booting": ignored,
        "stale_events": summary["stale_events"], "cycles": summary["cycles"],
        "crashed": res["thread_error"] is not None or res["error"] is not None,
        "_ticks": res["ticks"], "_t_reboot": t_r, "_t_ok": t_ok,
        "_rx": [(r[0], r[2]) for r in res["rx"]], "_sent_t": [s[0] for s in bus.sent],
    }


# ---------------------------------------------------------------------------------------------------
# fuzz
# ---------------------------------------------------------------------------------------------------
#: what the daemon listens to: ID -> (kind, DLC)
LISTEN = {IDS.encoder: ("encoder", DLC_ENCODER), IDS.truth: ("truth", DLC_TRUTH),
          IDS.brake_status: ("status", DLC_BRAKE_STATUS),
          IDS.heartbeat_encoder: ("hb_encoder", DLC_HEARTBEAT),
          IDS.heartbeat_brake: ("hb_brake", DLC_HEARTBEAT)}
OUTCOMES = ("ignored", "bad", "encoder", "truth", "status", "hb_encoder", "hb_brake")


def fuzz_frames(n: int, seed: int = 0) -> list[can.Message]:
    """``n`` random frames: 90 % on the IDs the daemon listens to (half with their DLC, half with a
    random one, random data; heartbeats often with a valid state byte), the rest on other standard
    IDs (never BRAKE_CMD: the brake node's own fuzz is tests/test_fuzz_frames.py); a few extended,
    remote and error frames among them."""
    rng = random.Random(seed)
    ids = list(LISTEN)
    others = [i for i in range(0x800) if i not in LISTEN and i != IDS.brake_cmd]
    out = []
    for _ in range(n):
        aid = rng.choice(ids) if rng.random() < 0.9 else rng.choice(others)
        spec = LISTEN.get(aid)
        dlc = spec[1] if spec is not None and rng.random() < 0.5 else rng.randint(0, 8)
        data = bytearray(rng.randbytes(dlc))
        if spec is not None and spec[0].startswith("hb") and dlc and rng.random() < 0.5:
            data[0] = rng.randint(0, 2)  # a valid state: the frame decodes, its firmware is random
        r = rng.random()
        ext, rtr, err = r < 0.01, 0.01 <= r < 0.02, 0.02 <= r < 0.025
        out.append(can.Message(arbitration_id=rng.randrange(1 << 29) if ext else aid, is_extended_id=ext,
                               is_remote_frame=rtr, is_error_frame=err, dlc=dlc,
                               data=b"" if rtr else bytes(data)))
    return out


def expected_outcome(msg: can.Message, firmware: tuple[int, int, int] = (0, 1, 0)) -> str:
    """What the host must make of a frame, from the DBC's rules alone (the codec is not used), for
    an identified device: a heartbeat naming an incompatible firmware is a bad frame (one in a
    row: driver/client.py refuses a node only when FW_CONFIRM in a row name the same)."""
    if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
        return "ignored"
    spec = LISTEN.get(msg.arbitration_id)
    if spec is None:
        return "ignored"
    kind, dlc = spec
    d = msg.data
    if len(d) != dlc or (kind.startswith("hb") and d[0] > 2):  # DLC, state 0..2
        return "bad"
    if kind.startswith("hb") and not (d[1] == firmware[0] and (d[2], d[3]) >= firmware[1:]):
        return "bad"
    return kind


def _client_counts(client) -> dict[str, int]:
    c = client.counters()
    return {"frames_rx": c["frames_rx"], "bad": c["bad_frames"], "encoder": c["encoder_frames"],
            "truth": c["truth_frames"], "hb_encoder": client.nodes["encoder"].heartbeats,
            "hb_brake": client.nodes["brake"].heartbeats}


def _check_counts(before: dict, after: dict, want: dict[str, int], n: int) -> dict:
    got = {k: after[k] - before[k] for k in after}
    named = ("bad", "encoder", "truth", "hb_encoder", "hb_brake")
    rest = got["frames_rx"] - sum(got[k] for k in named)  # status frames and ignored ones: no counter
    ok = got["frames_rx"] == n and all(got[k] == want[k] for k in named) \
        and rest == want["status"] + want["ignored"]
    return {"expected": want, "counted": {**{k: got[k] for k in named}, "status+ignored": rest,
                                          "frames_rx": got["frames_rx"]}, "all_counted": ok}


def run_fuzz_direct(n: int = 100_000, seed: int = 11) -> dict:
    """``n`` fuzzed frames into the daemon's frame handler (its client, its truth callback), after a
    valid start (both nodes' heartbeats, one encoder sample)."""
    from driver.config import parse_config
    from driver.daemon import Daemon
    from driver.protocol import EncoderSample, Heartbeat, encode_encoder, encode_heartbeat

    bus, other = _virtual_pair()
    try:
        daemon = Daemon(bus, parse_config({"loop": {"status_every": 0.0}}), status=None, warm_up=False)
        client = daemon.client
        hb = encode_heartbeat(Heartbeat(1, tuple(daemon.cfg.firmware), 0))
        for aid in (IDS.heartbeat_encoder, IDS.heartbeat_brake):
            client.handle(can.Message(arbitration_id=aid, is_extended_id=False, data=hb))
        client.handle(can.Message(arbitration_id=IDS.encoder, is_extended_id=False,
                                  data=encode_encoder(EncoderSample((0, 0, 0), 0, 0))))
        frames = fuzz_frames(n, seed)
        want = dict.fromkeys(OUTCOMES, 0)
        for m in frames:
            want[expected_outcome(m)] += 1
        before = _client_counts(client)
        crashes: dict[str, int] = {}
        t0 = time.perf_counter()
        handle = client.handle
        for m in frames:
            try:
                handle(m)
            except Exception as err:  # noqa: BLE001 — counting them is the point
                name = type(err).__name__
                crashes[name] = crashes.get(name, 0) + 1
        wall = time.perf_counter() - t0
        out = _check_counts(before, _client_counts(client), want, n)
    finally:
        bus.shutdown()
        other.shutdown()
    return {"frames": n, "seed": seed, "crashes": sum(crashes.values()), "crash_types": crashes,
            "us_per_frame": wall / n * 1e6, **out}


def run_fuzz_bus(n: int = 20_000, seed: int = 12, scenario: int = 3, samples: int = 3000) -> dict:
    """Fuzzed frames through the bus while the daemon runs against the emulator (lockstep,
    in-process ``virtual``; the device advances alone after 2 ms without an answer), from the
    moment the daemon has identified both nodes. The device runs until every fuzzed frame is
    sent and at least ``samples`` samples have passed (a lockstep device paced by a fast host
    would otherwise end the run before a slower fuzzer has sent them all)."""
    from driver.config import parse_config
    from driver.daemon import Daemon
    from firmware_sim.emulator import Emulator

    name = f"fuzz-{os.getpid()}-{next(_chan)}"
    dev, host, fz = (can.Bus(interface="virtual", channel=name) for _ in range(3))
    frames = fuzz_frames(n, seed)
    want = dict.fromkeys(OUTCOMES, 0)
    for m in frames:
        want[expected_outcome(m)] += 1
    error = None
    try:
        emu = Emulator(dev, scenario, clock="lockstep", lockstep_timeout=0.002)
        daemon = Daemon(host, parse_config({"scene": {"type": "profile", "scenario": scenario},
                                            "loop": {"status_every": 0.0}}), status=None)
        sent = [0]

        def fuzz() -> None:
            # from the moment both nodes are identified: before, the start-up check refuses the
            # first heartbeat naming an incompatible firmware at once, by design
            nodes = daemon.client.nodes
            end = time.monotonic() + 30.0
            while not (nodes["encoder"].seen and nodes["brake"].seen) and time.monotonic() < end:
                time.sleep(0.001)
            per = max(1, n // samples)  # spread over the run
            for i in range(0, n, per):
                if not emu.running and i:
                    break
                for m in frames[i:i + per]:
                    fz.send(m)
                    sent[0] += 1
                time.sleep(0.0002)
            while emu.running and emu.k < samples and time.monotonic() < end:
                time.sleep(0.001)
            emu.stop()

        emu.start(None)  # until the fuzzer stops it
        th = threading.Thread(target=fuzz, daemon=True)
        th.start()
        _stop_when(emu, daemon, margin=0.1)
        try:
            summary = daemon.run()
        except Exception as err:  # noqa: BLE001 — a crash, reported
            error, summary = repr(err), daemon.summary
        th.join(10)
        emu.stop()
        before = dict.fromkeys(("frames_rx", "bad", "encoder", "truth", "hb_encoder", "hb_brake"), 0)
        c = _client_counts(daemon.client)
        # the device's own frames: all valid; the fuzzer's: as expected
        dev_frames = emu.tx_frames
        node = emu.brake  # samples since the brake node last accepted a command, at the end
        idle_at_end = None if node.last_valid is None else node.n - node.last_valid
    finally:
        for b in (dev, host, fz):
            b.shutdown()
    all_in = c["frames_rx"] == dev_frames + sent[0]
    bad_ok = c["bad"] - before["bad"] == want["bad"] if sent[0] == n else None
    return {"frames": sent[0], "seed": seed, "device_frames": dev_frames, "frames_rx": c["frames_rx"],
            "all_received": all_in, "bad_frames": c["bad"], "bad_expected": want["bad"], "bad_match": bad_ok,
            "crashes": int(error is not None or emu.thread_error is not None), "error": error,
            "cycles": summary.get("cycles"), "step_errors": summary.get("step_errors"),
            "stale_events": summary.get("stale_events"), "samples": emu.k,
            "node_idle_at_end": idle_at_end}


# ---------------------------------------------------------------------------------------------------
# the bench
# ---------------------------------------------------------------------------------------------------
def add_run_args(p) -> None:
    p.add_argument("--plots", metavar="DIR", help="write the campaign's figures into DIR")
    p.add_argument("--seed", type=int, default=1, help="fault injection seed (default 1)")
    p.add_argument("--rates", default=",".join(f"{r:g}" for r in RATES), metavar="LIST",
                   help="frame loss rates each way (default 0,0.01,0.05,0.1; 0 is the baseline)")
    p.add_argument("--fuzz", type=int, default=100_000, metavar="N",
                   help="fuzzed frames into the frame handler (default 100000)")
    p.add_argument("--bus-fuzz", type=int, default=20_000, metavar="N",
                   help="fuzzed frames through the bus with the daemon running (default 20000)")
    p.add_argument("--kills", type=int, default=3, metavar="N", help="SIGKILLs, one daemon each (default 3)")
    p.add_argument("--duration", type=float, default=3.0, metavar="S",
                   help="real-time duplicates/delay-spike run (default 3 s)")


def _public(d: dict) -> dict:
    return {k: v for k, v in d.items() if not k.startswith("_")}


def _rates(text: str) -> list[float]:
    try:
        rates = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        msg = f"haptics bench faults: --rates: expected numbers like 0,0.01,0.05, got {text!r}"
        raise SystemExit(msg) from None
    if not rates or any(not 0 <= r < 1 for r in rates):
        raise SystemExit(f"haptics bench faults: --rates: each rate must be in [0, 1), got {text!r}")
    return rates


class _Quiet:
    """Fuzzing logs thousands of 'node rebooted' warnings by design: keep the bench output readable."""

    def __enter__(self) -> None:
        import logging

        self.loggers = [logging.getLogger(n) for n in ("driver", "firmware_sim", "estimator")]
        self.levels = [lg.level for lg in self.loggers]
        for lg in self.loggers:
            lg.setLevel(logging.CRITICAL)

    def __exit__(self, *exc) -> None:
        for lg, lv in zip(self.loggers, self.levels, strict=True):
            lg.setLevel(lv)


def _guarded(fn: Callable[[], dict], what: str) -> dict:
    """Run one campaign item; an exception is a crash, reported (the bench goes on)."""
    try:
        return fn()
    except Exception as err:  # noqa: BLE001 — reported as a crash
        return {"error": f"{what}: {type(err).__name__}: {err}", "crashed": True}


def run(args) -> dict:
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    rates = _rates(args.rates)
    loss = [_guarded(lambda r=r: run_loss(r, args.seed), f"loss {r}") for r in rates]
    offline = offline_reference()
    dup = _guarded(lambda: run_dup_delay(args.duration, seed=args.seed + 2), "duplicates/delay")
    kill = _guarded(lambda: run_kill(args.kills), "kill")
    reboot = {node: _guarded(lambda node=node: run_reboot(node=node), f"reboot {node}")
              for node in ("both", "encoder", "brake")}
    with _Quiet():
        fuzz = _guarded(lambda: run_fuzz_direct(args.fuzz, seed=args.seed + 10), "fuzz")
        fuzz_bus = _guarded(lambda: run_fuzz_bus(args.bus_fuzz, seed=args.seed + 11), "bus fuzz")
    crashes = (sum(bool(r.get("crashed")) for r in loss) + bool(dup.get("crashed"))
               + bool(kill.get("device_crashed") or kill.get("crashed"))
               + sum(bool(r.get("crashed")) for r in reboot.values())
               + fuzz.get("crashes", 1) + fuzz_bus.get("crashes", 1))
    out = {
        "loss": [_public(r) for r in loss],
        "kill_to_zero_ms": kill.get("kill_to_zero_ms"),
        "reboot_resync_ms": reboot["both"].get("reboot_resync_ms"),
        "fuzzed_frames": fuzz.get("frames", 0),
        "crashes": crashes,
        "loss_offline_reference": offline,
        "duplicates_delay": _public(dup),
        "kill": _public(kill),
        "reboot": {k: _public(v) for k, v in reboot.items()},
        "fuzz": fuzz,
        "fuzz_bus": fuzz_bus,
        "wall_s": time.perf_counter() - t0,
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
    }
    if args.plots:
        from tools.bench.faults_figures import write_all

        paths = write_all(args.plots, loss=[r for r in loss if "_t" in r], offline=offline,
                          kill=kill if "_runs" in kill else None,
                          reboot=reboot["both"] if "_t_reboot" in reboot["both"] else None,
                          dup=dup if "_enc_seq" in dup else None)
        out["figures"] = [str(p) for p in paths]
    return out
