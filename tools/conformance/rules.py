"""The conformance rules, each a named check of docs/protocol.md with its own failure message.

:func:`run` drives one session against a device on a :class:`~tools.conformance.link.Link`:
boot, a steady phase, then each rule's own experiment, the reboot last. A rule that fails says
which rule (its id, the section of docs/protocol.md) and what was seen; one rule failing does not
stop the others. Sample numbers below are the tester's ENCODER frames (tools/conformance/link.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from tools.conformance.base import B, RuleFailure, Session, Skip, boot, steady
from tools.conformance.checks import (
    duplicate_frame,
    r_applies,
    r_boot,
    r_conflict,
    r_dlc,
    r_encoder,
    r_heartbeat,
    r_reboot,
    r_recovery,
    r_status,
    r_watchdog,
    rejects,
    stale_frame,
)
from tools.conformance.link import LATE, ConformanceError, Link


@dataclass(frozen=True)
class Rule:
    id: str
    section: str  # of docs/protocol.md
    title: str
    check: Callable[[Link, Session], None]


@dataclass
class Result:
    rule: str
    section: str
    title: str
    status: str  # "pass", "fail" or "skip"
    message: str = ""

    def line(self) -> str:
        tail = f": {self.message}" if self.message else ""
        return f"{self.status.upper():<4}  {self.rule:<24} {self.title}{tail}"


RULES: tuple[Rule, ...] = (
    Rule("boot", "Boot", "power-on: BOOT heartbeats, ENCODER from counter 0 flagged as booting", r_boot),
    Rule("heartbeat.rate", "Heartbeats", "each node's heartbeat every 100 samples, OPERATIONAL", r_heartbeat),
    Rule("encoder.counter", "ENCODER", "ENCODER counter +1 per sample, status clear", r_encoder),
    Rule("status.rate", "BRAKE_STATUS", "BRAKE_STATUS every 10 samples, defined values", r_status),
    Rule("brake.applies", "BRAKE_CMD", "a valid command is applied and reported", r_applies),
    Rule("reject.stale_counter", "BRAKE_CMD", "a counter behind the last accepted is rejected",
         rejects("reject.stale_counter", "with a counter behind the last accepted one", stale_frame)),
    Rule("reject.duplicate_counter", "BRAKE_CMD", "a repeated counter is rejected",
         rejects("reject.duplicate_counter", "repeating the last accepted counter", duplicate_frame)),
    Rule("reject.bad_crc", "BRAKE_CMD", "a wrong CRC-8 is rejected",
         rejects("reject.bad_crc", "with a wrong CRC-8", lambda k: k.command(B, crc_ok=False))),
    Rule("reject.wrong_dlc", "BRAKE_CMD", "a frame of 7 bytes is rejected",
         rejects("reject.wrong_dlc", "of 7 bytes", lambda k: k.command(B, dlc=7))),
    Rule("reject.out_of_range", "BRAKE_CMD", "a current above 2 A is rejected",
         rejects("reject.out_of_range", "asking for 2.0001 A", lambda k: k.command(raw=(20001, 0, 0)))),
    Rule("watchdog.timing", "Watchdog", "currents zero exactly 5 ms after the last command, FAULT announced",
         r_watchdog),
    Rule("watchdog.recovery", "Watchdog", "after an expiry the next command (any counter) is applied",
         r_recovery),
    Rule("conflict.report", "Command conflict", "two command streams set BRAKE_STATUS bit 3, then it clears",
         r_conflict),
    Rule("reboot", "Reboot", "a reboot: BOOT, counter from 0, commands ignored while booting, zero until "
         "commanded, rejected count reset", r_reboot),
    Rule("frames.dlc", "Frames", "every frame has the DBC's length", r_dlc),
)
IDS = tuple(r.id for r in RULES)


def run(link: Link, only: tuple[str, ...] | None = None) -> list[Result]:
    """One session (module docstring); a device that stops answering fails the rules not yet run."""
    ses = Session()
    results: list[Result] = []
    rules = [r for r in RULES if only is None or r.id in only]
    try:
        link.first()
        boot(link, ses)
        steady(link, ses)
    except ConformanceError as err:
        return [Result(r.id, r.section, r.title, "fail", f"the device stopped answering: {err}")
                for r in rules]
    for i, r in enumerate(rules):
        try:
            r.check(link, ses)
            results.append(Result(r.id, r.section, r.title, "pass"))
        except RuleFailure as err:
            results.append(Result(r.id, r.section, r.title, "fail", err.message))
        except Skip as err:
            results.append(Result(r.id, r.section, r.title, "skip", str(err)))
        except ConformanceError as err:
            results.append(Result(r.id, r.section, r.title, "fail", f"the device stopped answering: {err}"))
            results += [Result(q.id, q.section, q.title, "fail", "not run: the device stopped answering")
                        for q in rules[i + 1:]]
            break
    realtime = getattr(link.target, "sample_timeout", 0.0) > 0 and "lockstep" not in link.target.name
    if realtime and link.late:
        worst = max(link.late.values())
        note = (f" (the tester answered {len(link.late)} samples over {LATE * 1e3:g} ms late, the worst "
                f"{worst * 1e3:.1f} ms: on a real-time device a failure here may be the tester's)")
        results = [Result(r.rule, r.section, r.title, r.status, r.message + note) if r.status == "fail" else r
                   for r in results]
    return results
