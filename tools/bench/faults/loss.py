"""Campaign item: random frame loss both ways, lockstep, the daemon's Table 3 per loss rate."""

from __future__ import annotations

import os
import threading
import time

import can
import numpy as np

from firmware_sim.faults import FaultConfig, LinkFaults
from tools.bench.faults.harness import IDS, CampaignInjector, LinkAwareLockstep, _chan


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
