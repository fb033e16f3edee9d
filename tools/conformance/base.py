"""What the conformance rules share: their failure, the session's findings, frame helpers."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from tools.conformance import spec as S
from tools.conformance.link import ConformanceError, Frame, Link

A = (0.05, 0.03, 0.02)  # [A] the steady command
B = (0.0, 0.11, 0.07)  # [A] what a rejected frame asks for (must never show)


class RuleFailure(AssertionError):
    def __init__(self, rule: str, message: str) -> None:
        super().__init__(f"{rule}: {message}")
        self.rule, self.message = rule, message


class Skip(Exception):
    """The rule cannot be checked on this device (the message says why)."""


@dataclass
class Session:
    """What the phases learnt, for the rules that come after them."""

    boot_end: int = -1
    steady: tuple[int, int] = (0, 0)
    notes: dict = field(default_factory=dict)


def sig(f: Frame, key: str) -> int:
    return int(f.signals[key])


def currents_of(f: Frame) -> tuple[float, float, float]:
    s = f.signals
    return (s["BST_Current1"], s["BST_Current2"], s["BST_Current3"])


def close_to(a: Sequence[float], b: Sequence[float], tol: float = 1.5e-3) -> bool:
    return all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def brake_heartbeats(link: Link, since: int = -1) -> list[Frame]:
    return [f for f in link.of("HEARTBEAT_BRAKE", since) if f.signals is not None]


def run_until(link: Link, cond: Callable[[], bool], limit: int, currents: Sequence[float] = A) -> bool:
    for _ in range(limit):
        if cond():
            return True
        link.step(link.command(currents))
    return cond()


def next_brake_heartbeat(link: Link, since: int, limit: int = 250, currents: Sequence[float] = A) -> Frame:
    """Run with valid commands until a brake heartbeat after ``since`` arrived; returns it."""
    run_until(link, lambda: bool(brake_heartbeats(link, since + 1)), limit, currents)
    got = brake_heartbeats(link, since + 1)
    if not got:
        raise RuleFailure("heartbeat.rate", f"no brake-node heartbeat within {limit} samples")
    return got[0]


# ---------------------------------------------------------------------------------------- phases
def boot(link: Link, ses: Session) -> None:
    """Answer until both nodes say OPERATIONAL and the ENCODER frames no longer flag the boot."""
    def up() -> bool:
        hb = [f for n in ("HEARTBEAT_ENC", "HEARTBEAT_BRAKE") for f in link.of(n)[-1:]]
        return (len(hb) == 2 and all(f.signals and sig(f, "HB_State") == 1 for f in hb)
                and not link.enc_status & S.ENC_REBOOT)
    if not run_until(link, up, 400, (0.0, 0.0, 0.0)):
        raise ConformanceError("the device did not become OPERATIONAL (both heartbeats, ENC_Status clear) "
                               "within 400 samples")
    ses.boot_end = link.s


def steady(link: Link, ses: Session, n: int = 420) -> None:
    start = link.s
    link.run(n, A)
    ses.steady = (start + 1, link.s)
