"""Fault injection for the emulated device: link faults on its outgoing/incoming frames, node faults.

Configured by :class:`FaultConfig` (a dataclass; :meth:`FaultConfig.from_dict` / :func:`load_faults`
read the same keys from TOML or a CLI dict)::

    seed = 1                     # every random choice below is reproducible from this
    [tx]                         # frames the device sends
    drop = 0.01                  # probability per frame
    duplicate = 0.01             # probability per frame (the copy follows immediately)
    corrupt = 0.001              # probability per frame of flipping one random data bit
    delay = 0.0                  # fixed extra latency [s]
    jitter = 0.0002              # extra latency uniform in [0, jitter] [s] (may reorder frames)
    [rx]                         # frames the device receives; same keys
    corrupt = 0.01
    [reboot]
    rate = 0.0                   # random reboots per second per node
    at = [1.5]                   # scheduled reboots [s of device time]
    node = "brake"               # "encoder", "brake" or "both"
    [glitch]
    rate = 0.001                 # probability per encoder sample
    counts = 64                  # jump size in encoder counts (random sign, one random joint)
    flagged = true               # set ENC_STATUS_GLITCH on the glitched sample
    [firmware]                   # a non-conforming firmware, for the conformance kit to catch
    heartbeat_every = 100        # samples between periodic heartbeats (the protocol's: 100)
    watchdog_samples = 5         # the brake node's watchdog [samples] (the protocol's: 5; --watchdog)
    accept_stale = false         # accept BRAKE_CMD counters that are not ahead of the last one
    ignore_crc = false           # accept BRAKE_CMD frames with a wrong checksum

Each purpose has its own RNG stream derived from ``seed``, so enabling one fault does not change the
random choices of another.
"""

from __future__ import annotations

import dataclasses
import heapq
import random
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can


class FaultConfigError(ValueError):
    """A fault configuration key or value is invalid; the message names the key."""


@dataclass(frozen=True)
class LinkFaults:
    drop: float = 0.0
    duplicate: float = 0.0
    corrupt: float = 0.0
    delay: float = 0.0  # [s]
    jitter: float = 0.0  # [s]

    @property
    def active(self) -> bool:
        return any((self.drop, self.duplicate, self.corrupt, self.delay, self.jitter))


@dataclass(frozen=True)
class RebootFaults:
    rate: float = 0.0  # [1/s] per node
    at: tuple[float, ...] = ()  # [s]
    node: str = "both"


@dataclass(frozen=True)
class GlitchFaults:
    rate: float = 0.0  # per encoder sample
    counts: int = 64  # encoder counts (at the encoder's resolution)
    flagged: bool = True


@dataclass(frozen=True)
class FirmwareFaults:
    """Rules of docs/protocol.md the emulated nodes break on purpose (tools/conformance must catch it)."""

    heartbeat_every: int = 100  # [samples]
    watchdog_samples: int | None = None  # None: the emulator's watchdog (5 ms)
    accept_stale: bool = False
    ignore_crc: bool = False

    @property
    def active(self) -> bool:
        return self != FirmwareFaults()


@dataclass(frozen=True)
class FaultConfig:
    seed: int = 0
    tx: LinkFaults = LinkFaults()
    rx: LinkFaults = LinkFaults()
    reboot: RebootFaults = RebootFaults()
    glitch: GlitchFaults = GlitchFaults()
    firmware: FirmwareFaults = FirmwareFaults()

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FaultConfig:
        """Build from a parsed TOML table; unknown keys and bad values raise FaultConfigError."""
        _keys(d, "faults", {"seed", "tx", "rx", "reboot", "glitch", "firmware"})
        seed = d.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise FaultConfigError(f"key 'seed': expected an integer, got {seed!r}")
        kw: dict[str, Any] = {"seed": seed}
        for side in ("tx", "rx"):
            if side in d:
                t = _keys(d[side], side, {f.name for f in dataclasses.fields(LinkFaults)})
                vals = {}
                for k, v in t.items():
                    vals[k] = _prob(v, f"{side}.{k}") if k in ("drop", "duplicate", "corrupt") \
                        else _nonneg(v, f"{side}.{k}")
                kw[side] = LinkFaults(**vals)
        if "reboot" in d:
            t = _keys(d["reboot"], "reboot", {"rate", "at", "node"})
            at = t.get("at", [])
            if not isinstance(at, list):
                raise FaultConfigError(f"key 'reboot.at': expected a list of times [s], got {at!r}")
            node = t.get("node", "both")
            if node not in ("encoder", "brake", "both"):
                raise FaultConfigError(f"key 'reboot.node': expected encoder, brake or both, got {node!r}")
            kw["reboot"] = RebootFaults(
                _nonneg(t.get("rate", 0.0), "reboot.rate"),
                tuple(sorted(_nonneg(v, f"reboot.at[{i}]") for i, v in enumerate(at))), node)
        if "glitch" in d:
            t = _keys(d["glitch"], "glitch", {"rate", "counts", "flagged"})
            n = t.get("counts", 64)
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise FaultConfigError(f"key 'glitch.counts': expected an integer ≥ 1, got {n!r}")
            flagged = t.get("flagged", True)
            if not isinstance(flagged, bool):
                raise FaultConfigError(f"key 'glitch.flagged': expected true or false, got {flagged!r}")
            kw["glitch"] = GlitchFaults(_prob(t.get("rate", 0.0), "glitch.rate"), n, flagged)
        if "firmware" in d:
            t = _keys(d["firmware"], "firmware", {f.name for f in dataclasses.fields(FirmwareFaults)})
            fw: dict[str, Any] = {}
            for k in ("heartbeat_every", "watchdog_samples"):
                if k in t:
                    n = t[k]
                    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                        raise FaultConfigError(f"key 'firmware.{k}': expected an integer ≥ 1 [samples], "
                                               f"got {n!r}")
                    fw[k] = n
            for k in ("accept_stale", "ignore_crc"):
                if k in t:
                    if not isinstance(t[k], bool):
                        raise FaultConfigError(f"key 'firmware.{k}': expected true or false, got {t[k]!r}")
                    fw[k] = t[k]
            kw["firmware"] = FirmwareFaults(**fw)
        return cls(**kw)


def load_faults(path: str | Path) -> FaultConfig:
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise FaultConfigError(f"cannot read fault file {p}: {err.strerror}") from err
    except tomllib.TOMLDecodeError as err:
        raise FaultConfigError(f"{p}: not valid TOML: {err}") from err
    try:
        return FaultConfig.from_dict(doc)
    except FaultConfigError as err:
        raise FaultConfigError(f"{p}: {err}") from err


def _keys(v: Any, where: str, allowed: set[str]) -> dict:
    if not isinstance(v, dict):
        raise FaultConfigError(f"key '{where}': expected a table, got {v!r}")
    bad = set(v) - allowed
    if bad:
        raise FaultConfigError(f"unknown key '{where}.{sorted(bad)[0]}': expected one of "
                               f"{', '.join(sorted(allowed))}")
    return v


def _nonneg(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not v >= 0:
        raise FaultConfigError(f"key '{key}': expected a number ≥ 0, got {v!r}")
    return float(v)


def _prob(v: Any, key: str) -> float:
    p = _nonneg(v, key)
    if p > 1:
        raise FaultConfigError(f"key '{key}': expected a probability in [0, 1], got {v!r}")
    return p


@dataclass
class LinkStats:
    frames: int = 0
    dropped: int = 0
    duplicated: int = 0
    corrupted: int = 0
    delayed: int = 0


@dataclass
class _Link:
    """One direction: random choices, and a heap of (release time, seq, frame) for delayed frames."""

    cfg: LinkFaults
    rng: random.Random
    stats: LinkStats = field(default_factory=LinkStats)
    pending: list = field(default_factory=list)
    seq: int = 0

    def push(self, msg: can.Message, now: float) -> list[can.Message]:
        """Apply the faults to one frame; returns the frames to deliver now (the rest are held)."""
        c, r, st = self.cfg, self.rng, self.stats
        st.frames += 1
        # Draw every random number for every frame so the streams stay aligned whatever the rates.
        u_drop, u_dup, u_cor, u_jit = r.random(), r.random(), r.random(), r.random()
        bit = r.getrandbits(16)
        if u_drop < c.drop:
            st.dropped += 1
            return []
        if u_cor < c.corrupt and msg.dlc > 0:
            st.corrupted += 1
            data = bytearray(msg.data)
            b = bit % (8 * len(data))
            data[b // 8] ^= 1 << (b % 8)
            msg = _copy(msg, bytes(data))
        out = [msg]
        if u_dup < c.duplicate:
            st.duplicated += 1
            out.append(_copy(msg, bytes(msg.data)))
        lag = c.delay + c.jitter * u_jit
        if lag <= 0:
            return out
        st.delayed += len(out)
        for m in out:
            self.seq += 1
            heapq.heappush(self.pending, (now + lag, self.seq, m))
        return []

    def due(self, now: float) -> list[can.Message]:
        out = []
        p = self.pending
        while p and p[0][0] <= now:
            out.append(heapq.heappop(p)[2])
        return out

    def next_release(self) -> float | None:
        return self.pending[0][0] if self.pending else None


def _copy(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                       dlc=msg.dlc, data=data, timestamp=msg.timestamp)


class FaultInjector:
    """Applies a FaultConfig; times are device time [s] (sample time in lockstep, wall in real time)."""

    def __init__(self, cfg: FaultConfig | None = None) -> None:
        self.cfg = cfg = cfg or FaultConfig()
        s = cfg.seed
        self.tx = _Link(cfg.tx, random.Random(f"{s}:tx"))
        self.rx = _Link(cfg.rx, random.Random(f"{s}:rx"))
        self._reboot_rng = random.Random(f"{s}:reboot")
        self._glitch_rng = random.Random(f"{s}:glitch")
        self._reboot_at = list(cfg.reboot.at)
        self.reboots = 0
        self.glitches = 0

    def outgoing(self, msg: can.Message, now: float) -> list[can.Message]:
        return self.tx.push(msg, now)

    def incoming(self, msg: can.Message, now: float) -> list[can.Message]:
        return self.rx.push(msg, now)

    def next_release(self) -> float | None:
        """Earliest device time at which a held frame (either direction) becomes due."""
        times = [t for t in (self.tx.next_release(), self.rx.next_release()) if t is not None]
        return min(times) if times else None

    def reboots_due(self, t: float, dt: float) -> tuple[str, ...]:
        """Nodes to reboot at the sample t: a scheduled time within half a sample, or the random rate."""
        rb = self.cfg.reboot
        hit = False
        while self._reboot_at and self._reboot_at[0] <= t + 0.5 * dt:
            self._reboot_at.pop(0)
            hit = True
        if rb.rate > 0 and self._reboot_rng.random() < rb.rate * dt:
            hit = True
        if not hit:
            return ()
        self.reboots += 1
        return ("encoder", "brake") if rb.node == "both" else (rb.node,)

    def glitch(self, counts: tuple[int, int, int]) -> tuple[tuple[int, int, int], bool]:
        """Maybe add a ±``counts`` jump to one joint; returns (counts, glitched)."""
        g = self.cfg.glitch
        if g.rate <= 0:
            return counts, False
        r = self._glitch_rng
        u, joint, sign = r.random(), r.randrange(3), r.choice((-1, 1))
        if u >= g.rate:
            return counts, False
        self.glitches += 1
        out = list(counts)
        out[joint] += sign * g.counts
        return (out[0], out[1], out[2]), True

    def stats(self) -> dict:
        return {"tx": dict(self.tx.stats.__dict__), "rx": dict(self.rx.stats.__dict__),
                "reboots": self.reboots, "glitches": self.glitches}
