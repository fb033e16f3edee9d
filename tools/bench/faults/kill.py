"""Campaign item: ``haptics daemon`` killed with SIGKILL while braking; time to zero current."""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from driver.protocol import (
    NODE_FAULT,
    WATCHDOG_EXPIRED,
)
from tools.bench.faults.harness import _V, Device, HubProcess, _spawn, pc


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
    daemon = _spawn("daemon", "--port", str(port), "--config", str(cfg), "--app-port", "0")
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
