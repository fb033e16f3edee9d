"""One conformance session, set up from what the caller has: a bus (and a target kind), or nothing
(a private ``virtual`` channel with our emulator on it). Used by ``haptics conformance``, the
pytest plugin (``--hil-conformance``) and the tests."""

from __future__ import annotations

import os
from collections.abc import Callable

import can

from firmware_sim.faults import FaultConfig, load_faults
from tools.conformance.link import Link
from tools.conformance.rules import Result, run
from tools.conformance.spec import Protocol
from tools.conformance.targets import EmulatorTarget, ExternalTarget, ProcessTarget

KINDS = ("external", "emulate", "emulate-process")


def check(open_bus: Callable[[], can.BusABC], kind: str = "external", *, node_base: int = 0x100,
          faults: str | os.PathLike | FaultConfig | None = None, watchdog: float = 0.005,
          bus_args: list[str] | None = None, reboot_cmd: str | None = None,
          only: tuple[str, ...] | None = None, timeout: float = 30.0) -> tuple[list[Result], str]:
    """Run the rules against a device; returns (results, the emulator process's output or '').

    ``open_bus()`` opens one connection to the bus (called once for the tester, once more for an
    in-process emulator). ``kind``: ``external`` (a device already on the bus, real time),
    ``emulate`` (our emulator in this process, lockstep, driven by the tester), ``emulate-process``
    (``haptics sim --lockstep`` in a child process on ``bus_args``). ``faults``: a fault file or
    config for an emulator (its ``[firmware]`` rules broken on purpose)."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    tester = open_bus()
    device_bus = None
    target = None
    try:
        if kind == "emulate":
            cfg = faults if isinstance(faults, FaultConfig) or faults is None else load_faults(faults)
            device_bus = open_bus()
            target = EmulatorTarget(device_bus, node_base=node_base, faults=cfg, watchdog=watchdog)
        elif kind == "emulate-process":
            if isinstance(faults, FaultConfig):
                raise ValueError("emulate-process takes a fault file's path (for `haptics sim --faults`)")
            target = ProcessTarget(bus_args or [], node_base=node_base, faults=faults, watchdog=watchdog)
        else:
            target = ExternalTarget(reboot_cmd)
        link = Link(tester, target, Protocol(node_base), timeout=timeout)
        results = run(link, only)
    finally:
        if target is not None:
            target.close()
        for b in (tester, device_bus):
            if b is not None:
                b.shutdown()
    return results, getattr(target, "output", "")


def summary(results: list[Result]) -> str:
    n = {s: sum(r.status == s for r in results) for s in ("pass", "fail", "skip")}
    return f"{n['pass']} passed, {n['fail']} failed, {n['skip']} skipped"
