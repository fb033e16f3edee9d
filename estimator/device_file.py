"""Device files: a device of one's own as TOML, parsed into :class:`~estimator.params.DeviceParams`.

The defaults are the paper's device (``estimator/params.py``); ``haptics device show`` prints them as
a commented device file to start from. Every section and key is optional::

    [geometry]                       # link lengths [m] (Table 1, libnifalcon signs), leg angles [deg]
    a = 0.06
    leg_angles_deg = [105.0, -15.0, -135.0]
    gravity = [0.0, 0.0, 9.81]       # [m/s²] in the base frame, used where a run has gravity on
    [inertia]                        # the bodies [kg, kg·m²] — or the lumped values I_a, m, arm_moment
    m_b = 0.016
    [damping]
    c_d = 0.01                       # [N·m·s/rad]
    [brake]
    torque_constant = 0.5            # [N·m/A]: τ = k I up to max_current
    max_current = 0.5                # [A], at most the wire's 2 A
    [encoder]
    bits = 14
    offsets_deg = [0.0, 0.0, 0.0]    # what each encoder reads with its joint at θ = 0
    [bus]
    node_base = 0x100

**The lumped convention.** The model sees the bodies only through I_a = I_m + a²(m_a/3 + m_b),
m = 3 m_b + m_c and the arm's gravity moment a(m_a/2 + m_b): four masses, three numbers. So
``[inertia] I_a``, ``m`` and ``arm_moment`` may be given directly (``haptics identify`` writes them);
each then replaces the value computed from the bodies, which stay in the file for reference.

**Plant overrides** (a scenario's ``plant = { ... }``, the emulated device's truth) use the same
sections and keys. A number is absolute; a string ``"+15%"`` is relative to the base, and a whole
section may be scaled at once (``inertia = "+15%"`` scales every mass and inertia, lumped ones
too). ``base`` is what they apply to: ``"host"`` (default: the host's device file), ``"paper"`` (the
defaults) or a device file's path (relative to the scenario file). An absolute body mass clears
the base's lumped values it feeds (the truth is then the bodies you gave).

Every unknown key or bad value raises :class:`DeviceFileError` with one line naming it.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .params import PAPER, DeviceParams

#: the wire's largest BRAKE_CMD current [A] (driver.protocol.CURRENT_CMD_MAX; the estimator
#: knows no bus, a test keeps the two equal)
WIRE_MAX_CURRENT = 2.0


class DeviceFileError(ValueError):
    """A device file (or a plant override) is invalid; the message names the key."""


@dataclass(frozen=True)
class Device:
    """A device file's contents: the model parameters, and where the device sits on the bus."""

    params: DeviceParams = PAPER
    node_base: int = 0x100
    source: str = "<defaults>"


# ---------------------------------------------------------------------- the schema
@dataclass(frozen=True)
class Key:
    """One device-file key: ``section.name``, what it reads and writes, and how it is checked."""

    section: str
    name: str
    unit: str
    doc: str
    get: Callable[[Device], Any]
    set: Callable[[Device, Any], Device]
    check: str  # "pos", "nonneg", "finite", "vec3", "deg3", "bits", "base", "current", "lumped"

    @property
    def path(self) -> str:
        return f"{self.section}.{self.name}"

    @property
    def scalar(self) -> bool:
        return self.check not in ("vec3", "deg3")


def _field(name: str) -> tuple[Callable, Callable]:
    return (lambda d: getattr(d.params, name),
            lambda d, v: replace(d, params=replace(d.params, **{name: v})))


def _k(section: str, name: str, unit: str, doc: str, check: str, attr: str | None = None) -> Key:
    get, put = _field(attr or name)
    return Key(section, name, unit, doc, get, put, check)


def _deg3(attr: str) -> tuple[Callable, Callable]:
    return (lambda d: tuple(math.degrees(v) for v in getattr(d.params, attr)),
            lambda d, v: replace(d, params=replace(d.params, **{attr: tuple(math.radians(e) for e in v)})))


def _torque_constant() -> tuple[Callable, Callable]:
    # the params hold the torque at the largest current; the file the constant, as datasheets do
    return (lambda d: d.params.brake_max_torque / d.params.brake_max_current,
            lambda d, v: replace(d, params=replace(d.params,
                                                   brake_max_torque=v * d.params.brake_max_current)))


def _max_current() -> tuple[Callable, Callable]:
    def put(d: Device, v: float) -> Device:
        k = d.params.brake_max_torque / d.params.brake_max_current  # keep the constant
        return replace(d, params=replace(d.params, brake_max_current=v, brake_max_torque=k * v))
    return (lambda d: d.params.brake_max_current, put)


KEYS: tuple[Key, ...] = (
    _k("geometry", "a", "m", "thigh (link a)", "pos"),
    _k("geometry", "b", "m", "shin (link b)", "pos"),
    _k("geometry", "c", "m", "leg offset c", "finite"),
    _k("geometry", "d", "m", "leg offset d", "finite"),
    _k("geometry", "e", "m", "leg offset e", "finite"),
    _k("geometry", "f", "m", "leg offset f (libnifalcon sign)", "finite"),
    _k("geometry", "g", "m", "link g (not used by the kinematics)", "finite", "g_link"),
    _k("geometry", "r", "m", "base radius r", "finite"),
    _k("geometry", "s", "m", "base offset s (libnifalcon sign)", "finite"),
    Key("geometry", "leg_angles_deg", "deg", "leg angles φ_i", *_deg3("leg_angles"), "deg3"),
    _k("geometry", "gravity", "m/s²", "gravity in the base frame (where a run has gravity on)", "vec3"),
    _k("inertia", "I_m", "kg·m²", "brake rotor inertia", "nonneg"),
    _k("inertia", "m_a", "kg", "link a", "nonneg"),
    _k("inertia", "m_b", "kg", "equivalent mass of link b", "nonneg"),
    _k("inertia", "m_c", "kg", "end effector", "nonneg"),
    _k("inertia", "I_a", "kg·m²", "lumped arm inertia (replaces I_m + a²(m_a/3 + m_b))", "lumped",
       "I_a_lumped"),
    _k("inertia", "m", "kg", "lumped platform mass (replaces 3 m_b + m_c)", "lumped", "m_lumped"),
    _k("inertia", "arm_moment", "kg·m", "lumped arm gravity moment (replaces a(m_a/2 + m_b))", "lumped",
       "arm_moment_lumped"),
    _k("damping", "c_d", "N·m·s/rad", "joint viscous damping", "nonneg"),
    Key("brake", "torque_constant", "N·m/A", "brake torque per coil current", *_torque_constant(), "pos"),
    Key("brake", "max_current", "A", "largest coil current (the brake's full torque)", *_max_current(),
        "current"),
    _k("encoder", "bits", "bits/rev", "encoder resolution", "bits", "encoder_bits"),
    Key("encoder", "offsets_deg", "deg", "what each encoder reads with its joint at θ = 0",
        *_deg3("encoder_offsets"), "deg3"),
    Key("bus", "node_base", "", "CAN ID base (a multiple of 0x10)", lambda d: d.node_base,
        lambda d, v: replace(d, node_base=v), "base"),
)
BY_PATH: dict[str, Key] = {k.path: k for k in KEYS}
SECTIONS: dict[str, tuple[Key, ...]] = {}
for _key in KEYS:
    SECTIONS[_key.section] = (*SECTIONS.get(_key.section, ()), _key)
#: the keys a whole-section "+N%" scales (not resolutions, currents, angles or vectors)
_SCALABLE = ("pos", "nonneg", "finite", "lumped")
#: the body keys each lumped value is computed from (an absolute plant body clears the lumped value)
_FEEDS = {"I_a_lumped": ("I_m", "m_a", "m_b"), "m_lumped": ("m_b", "m_c"),
          "arm_moment_lumped": ("m_a", "m_b")}


# ---------------------------------------------------------------------- value checks
def _fail(where: str, key: str, expected: str, got: Any) -> DeviceFileError:
    return DeviceFileError(f"{where}: key '{key}': expected {expected}, got {got!r}")


def _number(v: Any, where: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _fail(where, key, "a finite number", v)
    return float(v)


def check_value(key: Key, v: Any, where: str) -> Any:
    """``v`` checked and converted for ``key`` (SI inside; degrees stay degrees, the setter converts)."""
    c, unit = key.check, f" [{key.unit}]" if key.unit else ""
    if c in ("vec3", "deg3"):
        if not isinstance(v, list | tuple) or len(v) != 3:
            raise _fail(where, key.path, f"a list of 3 numbers{unit}", v)
        return tuple(_number(e, where, f"{key.path}[{i}]") for i, e in enumerate(v))
    if c == "bits":
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 16:
            raise _fail(where, key.path, "an integer 1..16 (bits/rev, the wire's at most)", v)
        return v
    if c == "base":
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 0x7F0 or v % 0x10:
            raise _fail(where, key.path, "a multiple of 0x10 in 0x000..0x7F0", v)
        return v
    x = _number(v, where, key.path)
    if c in ("pos", "lumped") and not x > 0:
        raise _fail(where, key.path, f"a number > 0{unit}", v)
    if c == "nonneg" and x < 0:
        raise _fail(where, key.path, f"a number ≥ 0{unit}", v)
    if c == "current" and not 0 < x <= WIRE_MAX_CURRENT:
        raise _fail(where, key.path, f"a current in (0, {WIRE_MAX_CURRENT:g}] A (the wire's range)", v)
    return x


def _check_model(d: Device, where: str) -> Device:
    """Checks across keys: a model whose lumped inertias are not positive cannot be integrated."""
    p = d.params
    if not p.I_a > 0:
        raise DeviceFileError(f"{where}: key 'inertia': the lumped arm inertia I_a = I_m + a²(m_a/3 + m_b) "
                              f"is {p.I_a:.4g} kg·m², expected > 0")
    if not p.m > 0:
        raise DeviceFileError(f"{where}: key 'inertia': the lumped platform mass m = 3 m_b + m_c is "
                              f"{p.m:.4g} kg, expected > 0")
    return d


# ---------------------------------------------------------------------- parsing
def device_from_dict(doc: dict, source: str = "<dict>") -> Device:
    """A Device from a parsed device file; raises DeviceFileError naming the first bad key."""
    if not isinstance(doc, dict):
        raise DeviceFileError(f"{source}: expected a TOML document (tables), got {type(doc).__name__}")
    d = Device(source=source)
    for sec, body in doc.items():
        if sec not in SECTIONS:
            raise DeviceFileError(f"{source}: key '{sec}' is unknown: expected one of the sections "
                                  + ", ".join(f"[{s}]" for s in SECTIONS))
        if not isinstance(body, dict):
            raise _fail(source, sec, f"a table [{sec}]", body)
        for name, v in body.items():
            key = BY_PATH.get(f"{sec}.{name}")
            if key is None:
                raise DeviceFileError(f"{source}: key '{sec}.{name}' is unknown: expected one of "
                                      + ", ".join(k.name for k in SECTIONS[sec]))
            d = key.set(d, check_value(key, v, source))
    return _check_model(d, source)


def parse_device(text: str, source: str = "<string>") -> Device:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise DeviceFileError(f"{source}: not valid TOML: {err}") from None
    return device_from_dict(doc, source)


def load_device(path: str | Path) -> Device:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        why = getattr(err, "strerror", None) or "not a text file"
        raise DeviceFileError(f"cannot read device file {p}: {why}") from None
    return parse_device(text, str(p))


# ---------------------------------------------------------------------- plant overrides
_PCT = re.compile(r"\s*([+-]?\d+(?:\.\d*)?(?:[eE][+-]?\d+)?)\s*%\s*")


@dataclass(frozen=True)
class PlantSpec:
    """A scenario's ``plant = { ... }``: the truth's parameters as overrides of ``base``."""

    base: str = "host"  # "host", "paper" or a device file's path
    #: (key path, absolute value | None, relative factor | None), in file order
    overrides: tuple[tuple[str, Any, float | None], ...] = ()

    @property
    def is_empty(self) -> bool:
        return self.base == "host" and not self.overrides


def _percent(v: Any) -> float | None:
    """1 + p/100 for a string "p%", else None."""
    if isinstance(v, str):
        m = _PCT.fullmatch(v)
        if m:
            return 1.0 + float(m.group(1)) / 100.0
    return None


def plant_spec(table: Any, where: str, relative_to: Path | None = None) -> PlantSpec:
    """Check a ``plant`` table (keys and value syntax; relative values resolve later)."""
    if not isinstance(table, dict):
        raise DeviceFileError(f"{where}: key 'plant': expected a table {{ inertia = \"+15%\", ... }}, "
                              f"got {table!r}")
    base, out = "host", []
    for sec, body in table.items():
        if sec == "base":
            if not isinstance(body, str) or not body:
                raise _fail(where, "plant.base", "\"host\", \"paper\" or a device file's path", body)
            base = body
            if body not in ("host", "paper"):
                p = Path(body)
                base = str(p if p.is_absolute() or relative_to is None else relative_to / p)
                load_device(base)  # fail now, naming the file
            continue
        if sec not in SECTIONS:
            raise DeviceFileError(f"{where}: key 'plant.{sec}' is unknown: expected base or one of the "
                                  "sections " + ", ".join(s for s in SECTIONS if s != "bus"))
        if sec == "bus":
            raise DeviceFileError(f"{where}: key 'plant.bus': the node base is where the device is on "
                                  "the bus, not part of the truth's model (use --node-base)")
        if (f := _percent(body)) is not None:  # the whole section, relatively
            if not f > 0:
                raise _fail(where, f"plant.{sec}", "a change above -100 %", body)
            out += [(k.path, None, f) for k in SECTIONS[sec] if k.check in _SCALABLE]
            continue
        if not isinstance(body, dict):
            raise _fail(where, f"plant.{sec}", f"a table of {sec} keys or a relative \"+N%\"", body)
        for name, v in body.items():
            key = BY_PATH.get(f"{sec}.{name}")
            if key is None:
                raise DeviceFileError(f"{where}: key 'plant.{sec}.{name}' is unknown: expected one of "
                                      + ", ".join(k.name for k in SECTIONS[sec]))
            f = _percent(v)
            if f is not None:
                if not key.scalar or key.check == "bits":
                    raise _fail(where, f"plant.{key.path}", "an absolute value (a relative one only "
                                "applies to a scalar)", v)
                if not f > 0:
                    raise _fail(where, f"plant.{key.path}", "a change above -100 %", v)
                out.append((key.path, None, f))
            else:
                out.append((key.path, check_value(key, v, f"{where}: plant"), None))
    return PlantSpec(base, tuple(out))


def plant_params(host: DeviceParams, spec: PlantSpec | None, where: str = "plant") -> DeviceParams:
    """The truth's parameters: ``spec`` applied to its base (the host's params for "host")."""
    if spec is None or spec.is_empty:
        return host
    if spec.base == "host":
        d = Device(host)
    else:
        base = PAPER if spec.base == "paper" else load_device(spec.base).params
        # the base describes the device; whether this run has gravity is the host's (the scenario's)
        d = Device(base if any(host.gravity) else base.without_gravity())
    for path, value, factor in spec.overrides:
        key = BY_PATH[path]
        if factor is None:
            d = key.set(d, value)
            attr = path.rpartition(".")[2]
            for lumped, bodies in _FEEDS.items():  # the bodies given: the truth is computed from them
                if attr in bodies:
                    d = replace(d, params=replace(d.params, **{lumped: None}))
            continue
        old = key.get(d)
        if old is None:  # a lumped value the base does not set: scaling the bodies already does it
            continue
        new = old * factor
        d = key.set(d, check_value(key, new, f"{where}: plant ({path} {100 * (factor - 1):+g} %)"))
    return _check_model(d, where).params


# ---------------------------------------------------------------------- comparing and writing
def mismatch(host: DeviceParams, plant: DeviceParams) -> dict[str, dict]:
    """Where the truth differs from the host's model: {key: {"host", "plant", "relative_pct"}} for
    every device-file key and lumped model value that differs ({} when they agree)."""
    hd, pd = Device(host), Device(plant)
    out: dict[str, dict] = {}
    items = [(k.path, k.get(hd), k.get(pd)) for k in KEYS if k.section != "bus"]
    items += [(f"model.{n}", getattr(host, n), getattr(plant, n)) for n in ("I_a", "m", "arm_gravity_moment")]
    for path, h, p in items:
        if h == p:
            continue
        rel = None
        if isinstance(h, float) and isinstance(p, float) and h != 0:
            rel = 100.0 * (p - h) / h
        out[path] = {"host": list(h) if isinstance(h, tuple) else h,
                     "plant": list(p) if isinstance(p, tuple) else p, "relative_pct": rel}
    return out


def _fmt(v: Any, key: Key) -> str:
    if key.check == "base":
        return f"0x{v:03X}"
    if key.check == "bits":
        return str(v)
    if isinstance(v, tuple):  # degrees to 12 digits: the defaults' radians(105.0) come back exactly
        return "[" + ", ".join(repr(float(f"{e:.12g}")) for e in v) + "]"
    return repr(float(v))


def to_toml(device: Device, header: str = "") -> str:
    """The device as a commented device file that parses back to the same parameters."""
    lines = [f"# {ln}" if ln else "#" for ln in header.splitlines()] + ([""] if header else [])
    for sec, keys in SECTIONS.items():
        lines.append(f"[{sec}]")
        for k in keys:
            v = k.get(device)
            unit = f" [{k.unit}]" if k.unit else ""
            if v is None:
                derived = {"I_a": device.params.I_a, "m": device.params.m,
                           "arm_moment": device.params.arm_gravity_moment}[k.name]
                lines.append(f"# {k.name} = {derived:.6g}   # {k.doc}{unit}; unset: derived from the bodies")
                continue
            lines.append(f"{k.name} = {_fmt(v, k)}   # {k.doc}{unit}")
        lines.append("")
    return "\n".join(lines)
