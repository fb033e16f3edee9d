"""``haptics bench faults``: the fault campaign of issue 6, every item measured and reported.

JSON (``--json PATH``; figures with ``--plots DIR``, :mod:`tools.bench.faults.figures`)::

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

import os
import time
from collections.abc import Callable

from tools.bench.faults.dup_delay import run_dup_delay
from tools.bench.faults.fuzz import run_fuzz_bus, run_fuzz_direct
from tools.bench.faults.harness import RATES
from tools.bench.faults.kill import run_kill
from tools.bench.faults.loss import offline_reference, run_loss
from tools.bench.faults.reboot import run_reboot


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
        from tools.bench.faults.figures import write_all

        paths = write_all(args.plots, loss=[r for r in loss if "_t" in r], offline=offline,
                          kill=kill if "_runs" in kill else None,
                          reboot=reboot["both"] if "_t_reboot" in reboot["both"] else None,
                          dup=dup if "_enc_seq" in dup else None)
        out["figures"] = [str(p) for p in paths]
    return out
