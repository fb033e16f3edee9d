"""The daemon's TOML configuration, and the loaders that turn it into the ControlStep's parts.

Every section and key is optional; ``driver/example_daemon.toml`` documents them all with their
defaults. Any unknown key or bad value raises :class:`ConfigError` with one line naming the key
and the expected value (the CLI prints it and exits 2)::

    config key 'observer.kind': expected one of 'ndo', 'ndo_best', 'momentum', got 'kalman'

Scenes (``[scene] type = ...``), the desired-force sources of ``estimator/scenes.py``:

* ``none`` — free motion: observer only, no controller, brakes released (S1/S2 offline);
* ``profile`` — a scenario's desired-force profile of time (``scenario = 3`` of the paper, or
  ``scenario_file`` + ``scenario``); a scenario without a desired force runs as ``none``, exactly
  like the offline runner. The scenario also gives the default observer gain and gravity flag;
* ``wall`` (``point``, ``normal``), ``sphere`` (``center``, ``radius``, ``inside``) — surface mode,
  optional ``normal_weight``, ``margin`` [m], ``damping`` [N·s/m];
* ``viscous`` (``b`` [N·s/m]).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from estimator.device_file import Device, DeviceFileError, load_device
from estimator.params import PAPER, DeviceParams
from estimator.registry import JOINT_STATE, NAMES, default_gain, make_estimator, spec
from estimator.scenario import Scenario, ScenarioError, load_scenario_file, paper_scenarios
from estimator.scene_spec import SURFACE_KEYS, SceneError, build_surface, parse_surface
from estimator.scenes import ProfileScene


class ConfigError(ValueError):
    """A daemon configuration key or value is invalid; the message names the key."""


JKF_KINDS = JOINT_STATE  # estimator/jump_kf.py: fixed rules, no gain
OBSERVERS = NAMES  # estimator.registry
FILTERS = ("kalman", "difference")
SCENES = ("none", "profile", "wall", "sphere", "viscous")
#: estimator.scene_spec's vocabulary, and the daemon's own profile scene
_SCENE_KEYS = {**SURFACE_KEYS, "profile": {"scenario", "scenario_file"}}
@dataclass(frozen=True)
class DaemonConfig:
    # [device]
    node_base: int = 0x100
    encoder_bits: int = 14
    firmware: tuple[int, int, int] = (0, 1, 0)  # minimum; the major version must match
    heartbeat_timeout: float = 2.0  # [s]
    gravity: bool | None = None  # None: the scenario's (profile scene), else the paper's (off)
    device: Device | None = None  # the device file (estimator/device_file.py); None: the paper's
    # [loop]
    dt: float = 1e-3  # [s], the device's sample period
    stale_limit: float = 0.010  # [s] without a fresh encoder sample -> brakes zero
    frame_timeout: float = 0.002  # [s] after the last frame before the timer fallback fires
    spin: float = 0.0003  # [s] before the next frame is due, poll instead of blocking (0: block)
    listen: float = 0.1  # [s] to watch for another host's commands before sending the first one
    budget: float | None = None  # [s] compute time that counts as an overrun (None: dt)
    status_every: float = 2.0  # [s], 0: no status lines
    rt_priority: int = 0  # SCHED_FIFO priority, 0: off
    cpu: int | None = None  # CPU to pin the loop to
    # [velocity]
    velocity_filter: str = "kalman"
    velocity_q: float | None = None  # process noise; None: the filter's default for encoder_bits
    # [observer]
    observer: str = "auto"  # estimator.registry; auto: the IMM over the jump-KF rules
    observer_gain: float | None = None  # None: the scenario's gain (or the paper defaults)
    # [scene]
    scene: dict = field(default_factory=lambda: {"type": "none"})
    # [telemetry]
    telemetry_path: str | None = None
    telemetry_capacity: int = 16384
    telemetry_every: float = 0.1
    telemetry_keep: int = 60_000  # rows kept in memory when there is no telemetry path
    source: str = "<defaults>"
    given: frozenset[str] = frozenset()  # the "section.key" names the document set explicitly

    # ------------------------------------------------------------------ derived
    @property
    def scenario(self) -> Scenario | None:
        """The scenario of a ``profile`` scene (None for the other scenes)."""
        return _scenario(self.scene) if self.scene["type"] == "profile" else None

    @property
    def controlled(self) -> bool:
        """Does the loop run the force-approximation controller (a scene with a desired force)?"""
        t = self.scene["type"]
        if t == "none":
            return False
        if t == "profile":
            return self.scenario.controlled  # type: ignore[union-attr]
        return True

    def params(self) -> DeviceParams:
        scn = self.scenario
        gravity = self.gravity if self.gravity is not None else (scn.gravity if scn is not None else False)
        bits = self.encoder_bits
        dev = PAPER if self.device is None else self.device.params
        base = dev if dev.encoder_bits == bits else replace(dev, encoder_bits=bits)
        return base if gravity else base.without_gravity()

    def gain(self) -> float:
        """The observer's gain; a fixed rule reports its input scale."""
        if not spec(self.observer).has_gain:
            return make_estimator(self.observer, self.params(), bits=self.encoder_bits, dt=self.dt).gain
        if self.observer_gain is not None:
            return self.observer_gain
        scn = self.scenario
        gains = scn.observer if scn is not None else None
        return default_gain(self.observer, gains, self.encoder_bits)  # type: ignore[return-value]


# ---------------------------------------------------------------------- value checks
def _fail(key: str, expected: str, got: Any) -> ConfigError:
    return ConfigError(f"config key '{key}': expected {expected}, got {got!r}")


def _number(v: Any, key: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _fail(key, "a finite number", v)
    if positive and not v > 0:
        raise _fail(key, "a number > 0", v)
    if nonneg and v < 0:
        raise _fail(key, "a number ≥ 0", v)
    return float(v)


def _integer(v: Any, key: str, lo: int, hi: int, what: str = "") -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise _fail(key, f"an integer {lo}..{hi}{what}", v)
    return v


def _choice(v: Any, key: str, options: tuple[str, ...]) -> str:
    if v not in options:
        raise _fail(key, "one of " + ", ".join(repr(o) for o in options), v)
    return v


def _bool(v: Any, key: str) -> bool:
    if not isinstance(v, bool):
        raise _fail(key, "true or false", v)
    return v


def _node_base(v: Any, key: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 0x7F0 or v % 0x10:
        raise _fail(key, "a multiple of 0x10 in 0x000..0x7F0", v)
    return v


def _firmware(v: Any, key: str) -> tuple[int, int, int]:
    if (not isinstance(v, list) or len(v) != 3
            or not all(isinstance(e, int) and not isinstance(e, bool) and 0 <= e <= 255 for e in v)):
        raise _fail(key, "[major, minor, patch], integers 0..255", v)
    return tuple(v)  # type: ignore[return-value]


def _telemetry_path(v: Any, key: str) -> str:
    if not isinstance(v, str) or Path(v).suffix.lower() not in (".npz", ".csv"):
        raise _fail(key, "a file name ending in .npz or .csv", v)
    return v


def _device_file(v: Any, key: str) -> Device:
    if not isinstance(v, str):
        raise _fail(key, "a device file's path (string)", v)
    try:
        return load_device(v)
    except DeviceFileError as err:
        raise ConfigError(f"config key '{key}': {err}") from None


def _positive(v: Any, key: str) -> float:
    return _number(v, key, positive=True)


def _nonneg(v: Any, key: str) -> float:
    return _number(v, key, nonneg=True)


@dataclass(frozen=True)
class Key:
    """One config key: where it is, the DaemonConfig field it sets and how its value is checked
    (``parse(value, "section.key") -> value``, raising ConfigError naming the key)."""

    section: str
    name: str
    field: str
    parse: Callable[[Any, str], Any]


#: every key of every section but [scene] (whose keys depend on its type: _SCENE_KEYS); the one
#: place a key is declared (its default is the DaemonConfig field's)
KEYS: tuple[Key, ...] = (
    Key("device", "node_base", "node_base", _node_base),
    Key("device", "encoder_bits", "encoder_bits", lambda v, k: _integer(v, k, 1, 16, " (bits/rev)")),
    Key("device", "firmware", "firmware", _firmware),
    Key("device", "heartbeat_timeout", "heartbeat_timeout", _positive),
    Key("device", "gravity", "gravity", lambda v, k: _bool(v, k)),
    Key("device", "file", "device", _device_file),
    Key("loop", "dt", "dt", _positive),
    Key("loop", "stale_limit", "stale_limit", _positive),
    Key("loop", "frame_timeout", "frame_timeout", _positive),
    Key("loop", "budget", "budget", _positive),
    Key("loop", "status_every", "status_every", _nonneg),
    Key("loop", "spin", "spin", _nonneg),
    Key("loop", "listen", "listen", _nonneg),
    Key("loop", "rt_priority", "rt_priority", lambda v, k: _integer(v, k, 0, 99, " (0: off)")),
    Key("loop", "cpu", "cpu", lambda v, k: _integer(v, k, 0, 4095, " (a CPU number)")),
    Key("velocity", "filter", "velocity_filter", lambda v, k: _choice(v, k, FILTERS)),
    Key("velocity", "q", "velocity_q", _positive),
    Key("observer", "kind", "observer", lambda v, k: _choice(v, k, OBSERVERS)),
    Key("observer", "gain", "observer_gain", _positive),
    Key("telemetry", "path", "telemetry_path", _telemetry_path),
    Key("telemetry", "capacity", "telemetry_capacity", lambda v, k: _integer(v, k, 64, 1 << 24, " (rows)")),
    Key("telemetry", "every", "telemetry_every", _positive),
    Key("telemetry", "keep", "telemetry_keep", lambda v, k: _integer(v, k, 1, 1 << 24, " (rows)")),
)
_SECTIONS: dict[str, set[str]] = {}
for _k in KEYS:
    _SECTIONS.setdefault(_k.section, set()).add(_k.name)
_SECTIONS["scene"] = {"type"} | set().union(*_SCENE_KEYS.values())
_SECTIONS = {s: _SECTIONS[s] for s in ("device", "loop", "velocity", "observer", "scene", "telemetry")}


def _section(doc: dict, name: str) -> dict:
    sec = doc.get(name, {})
    if not isinstance(sec, dict):
        raise _fail(name, f"a table [{name}]", sec)
    bad = sorted(set(sec) - _SECTIONS[name])
    if bad:
        raise ConfigError(f"config key '{name}.{bad[0]}' is unknown: expected one of "
                          + ", ".join(sorted(_SECTIONS[name])))
    return sec


def _scenario(scene: dict) -> Scenario:
    sid = scene.get("scenario")
    if isinstance(sid, bool) or not isinstance(sid, int | str):  # a list or table is no id (nor hashable)
        raise _fail("scene.scenario", "a scenario id (an integer or a string)", sid)
    try:
        if "scenario_file" in scene:
            table = {str(s.id): s for s in load_scenario_file(scene["scenario_file"])}
            if str(sid) not in table:
                raise _fail("scene.scenario", f"one of the ids in {scene['scenario_file']} "
                            f"({', '.join(table)})", sid)
            return table[str(sid)]
    except ScenarioError as err:
        raise ConfigError(f"config key 'scene.scenario_file': {err}") from None
    table = paper_scenarios()
    if sid not in table:
        raise _fail("scene.scenario", "a paper scenario id " + ", ".join(map(str, table)), sid)
    return table[sid]


def _scene(sec: dict) -> dict:
    kind = _choice(sec.get("type", "none"), "scene.type", SCENES)
    bad = sorted(set(sec) - {"type"} - _SCENE_KEYS[kind])
    if bad:
        raise ConfigError(f"config key 'scene.{bad[0]}' does not apply to scene type {kind!r}: expected "
                          + (", ".join(sorted(_SCENE_KEYS[kind])) or "no other keys"))
    out: dict[str, Any] = {"type": kind}
    if kind == "profile":
        if "scenario" not in sec:
            raise ConfigError("config key 'scene.scenario' is missing: a profile scene needs a scenario id")
        out["scenario"] = sec["scenario"]
        if "scenario_file" in sec:
            if not isinstance(sec["scenario_file"], str):
                raise _fail("scene.scenario_file", "a path (string)", sec["scenario_file"])
            out["scenario_file"] = sec["scenario_file"]
        _scenario(out)  # fail now, not at start-up
    elif kind != "none":
        try:
            out = parse_surface(sec, kind)
        except SceneError as err:
            raise ConfigError(f"config key 'scene.{err.key}'{err.text}") from None
    return out


def parse_scene(sec: dict) -> dict:
    """A ``[scene]`` table (or an app's ``set_scene`` scene) checked and normalised; raises
    :class:`ConfigError` naming the bad key (``scene.KEY``)."""
    if not isinstance(sec, dict):
        raise _fail("scene", "a table with a type", sec)
    return _scene(sec)


# ---------------------------------------------------------------------- parsing
def parse_config(doc: dict, source: str = "<dict>", device: str | None = None) -> DaemonConfig:
    """Validate a parsed TOML document; raises :class:`ConfigError` naming the first bad key.
    ``device`` (``--device``) replaces the document's ``device.file``."""
    if not isinstance(doc, dict):
        raise ConfigError(f"{source}: expected a TOML document (tables), got {type(doc).__name__}")
    bad = sorted(set(doc) - set(_SECTIONS))
    if bad:
        raise ConfigError(f"config key '{bad[0]}' is unknown: expected one of the sections "
                          + ", ".join(f"[{s}]" for s in _SECTIONS))
    kw: dict[str, Any] = {"source": source}
    secs = {name: _section(doc, name) for name in _SECTIONS}
    for key in KEYS:
        sec = secs[key.section]
        if key.name in sec:
            kw[key.field] = key.parse(sec[key.name], f"{key.section}.{key.name}")
    kw["given"] = frozenset(f"{s}.{k}" for s, sec in secs.items() for k in sec)
    if device is not None:
        kw["device"] = _device_file(device, "--device")
    if "device" in kw:  # the device file says where the device is and how it senses, unless told here
        for name in ("node_base", "encoder_bits"):
            dev = kw["device"].node_base if name == "node_base" else kw["device"].params.encoder_bits
            if name in kw and kw[name] != dev:
                raise ConfigError(f"config key 'device.{name}' = {kw[name]!r} disagrees with the device file "
                                  f"{kw['device'].source} ({dev!r}): set it in one place")
            kw[name] = dev
    # checks across keys
    dt = kw.get("dt", DaemonConfig.dt)
    if kw.get("stale_limit", DaemonConfig.stale_limit) < dt:
        raise _fail("loop.stale_limit", f"at least one period (loop.dt = {dt} s)", kw.get("stale_limit"))
    if kw.get("spin", DaemonConfig.spin) >= dt:
        raise _fail("loop.spin", f"less than one period (loop.dt = {dt} s)", kw.get("spin"))
    if kw.get("frame_timeout", DaemonConfig.frame_timeout) < dt:
        raise _fail("loop.frame_timeout", f"at least one period (loop.dt = {dt} s)", kw.get("frame_timeout"))
    if "observer_gain" in kw and not spec(kw.get("observer", DaemonConfig.observer)).has_gain:
        raise ConfigError(f"config key 'observer.gain': {kw['observer']} has no gain (a fixed rule sets "
                          "it, estimator/registry.py); remove the key")
    kw["scene"] = _scene(secs["scene"])
    return DaemonConfig(**kw)


def parse_toml(text: str, source: str = "<string>", device: str | None = None) -> DaemonConfig:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None
    return parse_config(doc, source, device)


def load_config(path: str | Path, device: str | None = None) -> DaemonConfig:
    """The config file at ``path``; ``device`` (``--device``) replaces its ``device.file``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read config file {p}: {err.strerror}") from None
    return parse_toml(text, str(p), device)


# ---------------------------------------------------------------------- loaders
def make_scene(cfg: DaemonConfig):
    """The scene callable for ControlStep, or None (free motion)."""
    s = cfg.scene
    if not cfg.controlled:
        return None
    if s["type"] == "profile":
        scn = cfg.scenario  # its desired force of time, or its own scene (S7's wall)
        return scn.make_scene() or ProfileScene(scn.desired)  # type: ignore[union-attr]
    try:
        return build_surface(s)
    except ValueError as err:
        raise ConfigError(f"config section [scene]: {err}") from None


def make_observer(cfg: DaemonConfig, params: DeviceParams):
    """The configured observer (estimator.registry); ``jkf``/``jkf_rate``/``jkf_brake`` are
    joint-state estimators built for the device's encoder resolution (they estimate θ̇
    themselves: no velocity filter then)."""
    gain = cfg.gain() if spec(cfg.observer).has_gain else None
    return make_estimator(cfg.observer, params, bits=cfg.encoder_bits, dt=cfg.dt, gain=gain)


class FiniteDifference:
    """Backward difference θ̇ = (θ_k − θ_{k−1}) / dt: a crude fallback filter (and test stand-in)."""

    def init(self, theta: tuple[float, float, float]) -> tuple[float, float, float]:
        return tuple(theta)  # type: ignore[return-value]

    def step(self, state, theta, dt: float):
        return theta, ((theta[0] - state[0]) / dt, (theta[1] - state[1]) / dt, (theta[2] - state[2]) / dt)


def make_velocity(cfg: DaemonConfig):
    """The velocity filter: estimator.kalman.KalmanVelocity (the default) or a finite difference."""
    if cfg.velocity_filter == "difference":
        return FiniteDifference()
    try:
        from estimator.kalman import KalmanVelocity
    except ImportError as err:
        raise ConfigError(f"config key 'velocity.filter': 'kalman' needs estimator.kalman ({err}); "
                          "expected 'difference' until it is installed") from None
    kw = {} if cfg.velocity_q is None else {"q": cfg.velocity_q}
    return KalmanVelocity(cfg.dt, cfg.encoder_bits, **kw)
