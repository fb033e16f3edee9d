"""The control daemon against a :class:`~tools.hil.device.HilDevice`: :func:`run_daemon`.

The daemon (``driver.daemon.Daemon``) runs in this process on the device's host bus with the
configuration a scenario implies: its ``profile`` scene (desired force, observer gains, gravity),
the chosen observer, and the host velocity filter of the given sensing
(``Sensing.velocity_filter``) — the same filter the offline runner builds for that sensing, so a
lockstep run through the bus and ``firmware_sim.offline.run_scenario(scn, observer, sensing=...)`` see the
same samples. In lockstep the daemon's timer fallback and stale limit are pushed out to the
lockstep timeout (the device never advances alone, so nothing is late).
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field

import numpy as np

from driver.daemon import Daemon
from estimator.metrics import table3
from estimator.registry import NAMES
from estimator.scenario import Scenario
from estimator.sensing import Sensing

from .device import HilDevice, HilOptions

OBSERVERS = NAMES  # estimator.registry; the joint-state estimators (jkf*) get no θ̇ filter


@dataclass
class DaemonRun:
    """One daemon run: telemetry (host), truth (device; in-process transports) and the summary."""

    scenario: Scenario
    observer: str
    sensing: Sensing
    telemetry: dict[str, np.ndarray]
    summary: dict
    truth: dict[str, np.ndarray] | None  # Emulator.truth(); None with the emulator in another process
    final_setpoint: tuple | None  # the brake node's setpoint after the run (in-process transports)
    device_stats: dict = field(default_factory=dict)  # Emulator.stats(), or {"haptics_sim": its output}
    daemon: Daemon | None = None  # the daemon that ran (its client's counters, table())

    @property
    def n(self) -> int:
        return len(self.telemetry["t"])

    @property
    def t(self) -> np.ndarray:
        return self.telemetry["t"]

    @property
    def F_hat(self) -> np.ndarray:
        return self.telemetry["F_hat"]

    @property
    def F_true(self) -> np.ndarray:
        """The true user force per sample: the emulator's record, else the TRUTH frames (1 mN)."""
        if self.truth is not None:
            return self.truth["F_user"][: self.n]
        return self.telemetry["F_true"]

    def table3(self, edges_excluded: bool = False) -> dict[str, float]:
        """Table 3 metrics of this run (``estimator.metrics.table3``), all samples or edges excluded."""
        scn = self.scenario
        args = (scn.force.edges(float(self.t[-1]) + scn.dt), scn.edge_window) if edges_excluded else ()
        return table3(self.t, self.F_true, self.F_hat, *args)


def _merge(base: dict, extra: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def daemon_config(scenario: Scenario, observer: str = "auto", *, encoder_bits: int = 14,
                  node_base: int = 0x100, lockstep: bool = True, timeout: float = 30.0,
                  scenario_file: str | os.PathLike | None = None, config: dict | None = None) -> dict:
    """The daemon's TOML document (as a dict) for ``scenario``; ``config`` overrides any key."""
    if observer not in OBSERVERS:
        raise ValueError(f"observer must be one of {', '.join(OBSERVERS)}, got {observer!r}")
    scene: dict = {"type": "profile", "scenario": scenario.id}
    if scenario_file is not None:
        scene["scenario_file"] = str(scenario_file)
    elif not isinstance(scenario.id, int):
        raise ValueError(f"scenario {scenario.id!r} is not a paper scenario: pass scenario_file=... so the "
                         "daemon's profile scene can load it")
    loop: dict = {"status_every": 0.0}
    if lockstep:  # the device waits for every command: no timer fallback, nothing is ever stale
        loop.update(stale_limit=timeout, frame_timeout=timeout)
    doc = {
        "scene": scene,
        "observer": {"kind": observer},
        "device": {"encoder_bits": encoder_bits, "node_base": node_base, "heartbeat_timeout": timeout},
        "loop": loop,
    }
    return _merge(doc, config or {})


def run_daemon(options: HilOptions | None = None, scenario: int | str | Scenario = 1, *,
               observer: str = "auto", sensing: Sensing | None = None, n_cycles: int | None = None,
               duration: float | None = None, lockstep: bool = True,
               scenario_file: str | os.PathLike | None = None, node_base: int = 0x100,
               config: dict | None = None, telemetry: str | os.PathLike | None = None) -> DaemonRun:
    """Run the daemon against a fresh emulated device; returns its telemetry, truth and summary.

    Lockstep: ``n_cycles`` control cycles (default: the scenario's duration). Real time
    (``lockstep=False``): ``duration`` s of wall time (default: the scenario's duration).
    The device is always closed (brakes zero, emulator stopped) before this returns."""
    options = options or HilOptions()
    dev = HilDevice(options, scenario, scenario_file=scenario_file, lockstep=lockstep, sensing=sensing,
                    truth_frames=True, node_base=node_base, client=False)
    scn = dev.scenario
    if n_cycles is None and duration is None:
        if lockstep:
            n_cycles = int(round(scn.duration / scn.dt))
        else:
            duration = scn.duration
    cfg = daemon_config(scn, observer, encoder_bits=dev.sensing.encoder_bits, node_base=node_base,
                        lockstep=lockstep, timeout=options.timeout, scenario_file=scenario_file,
                        config=config)
    try:
        dev.open()
        daemon = Daemon(dev.host_bus, cfg, velocity=dev.sensing.velocity_filter(scn.dt), status=None,
                        telemetry=telemetry)
        dev.start()
        summary = daemon.run(n_cycles=n_cycles, duration=duration)
    finally:
        dev.close()
    truth = dev.emulator.truth() if dev.emulator is not None else None
    stats = dev.emulator.stats() if dev.emulator is not None else {"haptics_sim": dev.process_output}
    return DaemonRun(scenario=scn, observer=observer, sensing=dev.sensing, telemetry=daemon.telemetry(),
                     summary=summary, truth=truth, final_setpoint=dev.final_setpoint, device_stats=stats,
                     daemon=daemon)


__all__ = ["DaemonRun", "OBSERVERS", "daemon_config", "run_daemon"]
