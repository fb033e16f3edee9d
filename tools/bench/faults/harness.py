"""The fault campaign's harness: the device with an injector that reports what it did, a lockstep
clock that listens to it, probes of what each end sent and received, the device in another process."""

from __future__ import annotations

import itertools
import multiprocessing as mp
import os
import re
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np

from driver.protocol import NodeIds
from firmware_sim.clock import LockstepClock
from firmware_sim.faults import FaultConfig, FaultInjector

ROOT = Path(__file__).resolve().parents[3]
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
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HAPTICS_PLACEMENT": "off"}  # as the campaign measured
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
