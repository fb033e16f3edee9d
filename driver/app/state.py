"""State and stats messages, read from the daemon's telemetry ring (the loop's own record).

The loop writes one row per cycle (driver/telemetry.py); the endpoint's thread copies the newest
rows and turns them into ``{"type": "state", ...}``. The contract's keys map onto telemetry fields
(:data:`CONTRACT`); every other field of the ring that is not loop bookkeeping goes out under its
own name (e.g. ``k``, ``theta_dot``, ``tau_cmd``, ``F_true``), so a quantity added to
``driver.telemetry.FIELDS`` later reaches the apps with no change here.
"""

from __future__ import annotations

import json
import math

from driver.telemetry import FLAG_APP_STALE, FLAG_RESYNC, TelemetryRing

from .messages import numbers_json

#: state key -> telemetry field (SI: s, m, m/s, rad, N, A)
CONTRACT = {"t": "t", "x": "x", "xdot": "xdot", "theta": "theta", "F_hat": "F_hat", "F_d": "F_d",
            "F_rendered": "F_rendered", "currents": "current"}
#: telemetry fields that are the loop's bookkeeping, not the device's state
INTERNAL = frozenset({"counter", "flags", "compute_us", "period_us"})


class StateView:
    """Builds state messages from a ring (the daemon's), newest row first."""

    def __init__(self, ring: TelemetryRing) -> None:
        self.ring = ring
        offs, at = {}, 0
        for name, w in ring.fields:
            offs[name] = (at, w)
            at += w
        self.layout = [(key, *offs[field]) for key, field in CONTRACT.items()]
        self.layout += [(name, *offs[name]) for name, _ in ring.fields
                        if name not in INTERNAL and name not in CONTRACT.values()]
        self.keys = [k for k, _, _ in self.layout]
        self._flags = offs["flags"][0]
        self._k = offs["k"][0]
        self._truth = offs["F_true"] if "F_true" in offs else None

    def newest_row(self) -> int:
        return self.ring.head - 1

    def newest_k(self) -> int:
        """The device sample number of the newest row (-1: none yet)."""
        h = self.ring.head
        return int(self.ring.buf[(h - 1) % self.ring.capacity, self._k]) if h > 0 else -1

    def numbers(self) -> tuple[str, int, int] | None:
        """(the newest row's numbers as a JSON object's inner text, its device sample number k, its
        flags), or
        None before the first row. ``F_true`` comes from the row before when the newest one's TRUTH
        frame has not arrived yet (it follows the command; at most one sample older)."""
        rows, newest = self.ring.newest(2)
        if newest < 0:
            return None
        vals = rows[-1].tolist()
        if self._truth is not None and len(rows) == 2:
            o, w = self._truth
            if math.isnan(vals[o]):
                vals[o:o + w] = rows[0, o:o + w].tolist()
        d = {key: vals[o] if w == 1 else vals[o:o + w] for key, o, w in self.layout}
        return numbers_json(d)[1:-1], int(vals[self._k]), int(vals[self._flags])


def state_message(numbers: str, status: dict) -> str:
    """``{"type": "state", <numbers>, "status": {...}}`` as text."""
    return f'{{"type":"state",{numbers},"status":{json.dumps(status, separators=(",", ":"))}}}'


def flag_status(flags: int) -> dict:
    return {"force_stale": bool(flags & FLAG_APP_STALE), "resync": bool(flags & FLAG_RESYNC), "flags": flags}


def finite(v):
    """``v`` with every NaN/inf number replaced by None, recursively (JSON has no NaN)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [finite(x) for x in v]
    return v


def stats_message(window: dict, seconds: float, mode: str, totals: dict) -> dict:
    """The loop's statistics over the last window (driver.timing summary) and since start."""
    return finite({"type": "stats", "mode": mode, "window_s": round(seconds, 3),
            "rate_hz": window["cycles"] / seconds if seconds > 0 else None,
            "compute_us": window["compute_us"], "period_jitter_us": window["period_jitter_us"],
            "overruns": window["overruns"], "missed_frames": window["missed_frames"],
            "stale_frames": window["stale_frames"], "timeouts": window["timeouts"], "total": totals})


__all__ = ["CONTRACT", "INTERNAL", "StateView", "finite", "flag_status", "state_message", "stats_message"]
