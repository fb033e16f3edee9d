"""The rules' experiments and checks (docs/protocol.md); the table of them is tools/conformance/rules.py.
Sample numbers are the tester's ENCODER frames (tools/conformance/link.py)."""

from __future__ import annotations

from collections.abc import Callable

import can

from tools.conformance import spec as S
from tools.conformance.base import (
    A,
    B,
    RuleFailure,
    Session,
    Skip,
    brake_heartbeats,
    close_to,
    currents_of,
    next_brake_heartbeat,
    run_until,
    sig,
)
from tools.conformance.link import Frame, Link


def r_boot(link: Link, ses: Session) -> None:
    first = link.frames[: next(i for i, f in enumerate(link.frames) if f.name == "ENCODER") + 1]
    if not any(f.name == "HEARTBEAT_ENC" for f in first):
        raise Skip("the device's power-on was not seen (it was running before the tester)")
    hb = next(f for f in first if f.name == "HEARTBEAT_ENC")
    if hb.signals is None or sig(hb, "HB_State") != 0:
        raise RuleFailure("boot", "the encoder node's first heartbeat does not say BOOT")
    enc = link.of("ENCODER")
    if sig(enc[0], "ENC_Counter") != 0 or not sig(enc[0], "ENC_Status") & S.ENC_REBOOT:
        raise RuleFailure("boot", f"the first ENCODER frame has counter {sig(enc[0], 'ENC_Counter')} and "
                          f"status {sig(enc[0], 'ENC_Status')}: expected counter 0 with bit 1 (boot)")
    bhb = brake_heartbeats(link)
    if not bhb or sig(bhb[0], "HB_State") != 0:
        raise RuleFailure("boot", "the brake node's first heartbeat does not say BOOT")


def r_dlc(link: Link, ses: Session) -> None:
    bad = [f for f in link.frames if f.signals is None]
    if bad:
        f = bad[0]
        want = link.proto.msg(f.name).length
        raise RuleFailure("frames.dlc", f"{len(bad)} frame(s) with the wrong length, first {f.name} "
                          f"(0x{f.msg.arbitration_id:03X}) after sample {f.after}: {len(f.msg.data)} bytes, "
                          f"the DBC says {want}")


def r_encoder(link: Link, ses: Session) -> None:
    a, b = ses.steady
    enc = [f for f in link.of("ENCODER", a, b)]
    ctr = [sig(f, "ENC_Counter") for f in enc]
    for i in range(1, len(ctr)):
        if ctr[i] != (ctr[i - 1] + 1) & 0xFF:
            raise RuleFailure("encoder.counter", f"ENCODER counter went {ctr[i - 1]} → {ctr[i]} at sample "
                              f"{enc[i].after}: expected +1 per sample (mod 256)")
    st = {sig(f, "ENC_Status") for f in enc}
    if st - {0}:
        raise RuleFailure("encoder.counter", f"ENC_Status {sorted(st - {0})} in steady operation: expected 0")


def intervals(frames: list[Frame]) -> list[int]:
    return [frames[i].after - frames[i - 1].after for i in range(1, len(frames))]


def r_heartbeat(link: Link, ses: Session) -> None:
    a, b = ses.steady
    want = link.proto.period("HEARTBEAT_ENC")
    for name, node in (("HEARTBEAT_ENC", "encoder"), ("HEARTBEAT_BRAKE", "brake")):
        hb = [f for f in link.of(name, a, b) if f.signals is not None]
        if len(hb) < 3:
            raise RuleFailure("heartbeat.rate", f"{len(hb)} {node}-node heartbeats in {b - a + 1} samples: "
                              f"expected one every {want} samples")
        iv = intervals(hb)
        off = [d for d in iv if abs(d - want) > 0]
        if off:
            raise RuleFailure("heartbeat.rate", f"{node}-node heartbeats {iv} samples apart: expected every "
                              f"{want} samples ({1000 / want:g} Hz)")
        states = {sig(f, "HB_State") for f in hb}
        if states != {1}:
            raise RuleFailure("heartbeat.rate", f"{node}-node heartbeats say {sorted(states)} in steady "
                              "operation: expected OPERATIONAL (1)")


def r_status(link: Link, ses: Session) -> None:
    a, b = ses.steady
    st = [f for f in link.of("BRAKE_STATUS", a, b) if f.signals is not None]
    want = link.proto.period("BRAKE_STATUS")
    iv = intervals(st)
    if len(st) < 3 or any(d != want for d in iv):
        raise RuleFailure("status.rate", f"BRAKE_STATUS {iv[:12]} samples apart: expected every {want}")
    for f in st:
        if sig(f, "BST_Watchdog") not in S.WATCHDOG or sig(f, "BST_Faults") > 15:
            raise RuleFailure("status.rate", f"BRAKE_STATUS after sample {f.after} has watchdog "
                              f"{sig(f, 'BST_Watchdog')}, faults {sig(f, 'BST_Faults')}: undefined values")


def r_applies(link: Link, ses: Session) -> None:
    a, b = ses.steady
    st = [f for f in link.of("BRAKE_STATUS", a + 200, b) if f.signals is not None]
    bad = [f for f in st if not close_to(currents_of(f), A) or sig(f, "BST_Watchdog") != 0
           or sig(f, "BST_Faults") != 0]
    if not st or bad:
        f = (bad or [None])[0]
        seen = (f"{currents_of(f)} A, watchdog {sig(f, 'BST_Watchdog')}, faults {sig(f, 'BST_Faults')}"
                if f else "none")
        raise RuleFailure("brake.applies", f"with {A} A commanded every sample the status says {seen}: "
                          "expected those currents, watchdog OK, no fault")


def rejects(rule: str, what: str, make: Callable[[Link], object]) -> Callable[[Link, Session], None]:
    def check(link: Link, ses: Session) -> None:
        hb0 = next_brake_heartbeat(link, link.s)
        r0 = sig(hb0, "HB_Rejected")
        link.run(3, A)
        s_bad = link.s
        link.step(make(link))  # the sample's only answer
        hb1 = next_brake_heartbeat(link, s_bad)
        r1 = sig(hb1, "HB_Rejected")
        st = [f for f in link.of("BRAKE_STATUS", s_bad + 1) if f.signals is not None]
        applied = [f for f in link.of("BRAKE_STATUS", s_bad + 1, s_bad + 2) if f.signals and
                   close_to(currents_of(f), B, 2e-4)]
        if r1 - r0 != 1 or applied:
            raise RuleFailure(rule, f"a BRAKE_CMD {what} was not rejected: the brake node's heartbeat "
                              f"rejected count went {r0} → {r1} (expected +1)"
                              + ("; its currents were applied" if applied else ""))
        if st and not sig(st[0], "BST_Faults") & S.F_REJECTED:
            raise RuleFailure(rule, f"a BRAKE_CMD {what} was counted, but the next BRAKE_STATUS does not "
                              "set bit 1 (frames rejected since the last status)")
    return check


def last_accepted(link: Link) -> int:
    return next(f.data[6] for s, f in reversed(link.sent) if len(f.data) == 8)


def stale_frame(link: Link) -> can.Message:
    return link.proto.brake_cmd(B, (last_accepted(link) - 1) & 0xFF)


def duplicate_frame(link: Link) -> can.Message:
    return link.proto.brake_cmd(B, last_accepted(link))


def r_watchdog(link: Link, ses: Session) -> None:
    link.run(20, A)
    k = link.s
    link.step(link.command(A))  # the last command answers sample k
    w = S.WATCHDOG_SAMPLES
    for _ in range(w + 8):
        if any(sig(f, "HB_State") == 2 for f in brake_heartbeats(link, k + 1)):
            break
        link.step()
    trip = [f for f in brake_heartbeats(link, k + 1) if sig(f, "HB_State") == 2]
    if not trip:
        raise RuleFailure("watchdog.timing", f"no FAULT heartbeat within {w + 8} samples of the last "
                          "command: the watchdog did not trip")
    d = trip[0].after - k
    ses.notes["watchdog_trip"] = (k, trip[0].after)
    after = [f for f in link.of("BRAKE_STATUS", trip[0].after) if f.signals is not None]
    for f in after:
        if (sig(f, "BST_Watchdog") != 1 or not sig(f, "BST_Faults") & S.F_WATCHDOG
                or not close_to(currents_of(f), (0.0, 0.0, 0.0), 1e-4)):
            raise RuleFailure("watchdog.timing", f"after the trip BRAKE_STATUS says watchdog "
                              f"{sig(f, 'BST_Watchdog')}, faults {sig(f, 'BST_Faults')}, {currents_of(f)} A: "
                              "expected EXPIRED, bit 0, zero currents")
    before = [f for f in link.of("BRAKE_STATUS", k + 1, trip[0].after - 1) if f.signals is not None]
    for f in before:
        if sig(f, "BST_Watchdog") != 0 or not close_to(currents_of(f), A):
            raise RuleFailure("watchdog.timing", f"BRAKE_STATUS after sample {f.after} (before the trip) "
                              f"says {currents_of(f)} A, watchdog {sig(f, 'BST_Watchdog')}: the setpoint "
                              f"must be held for {w} ms")
    # the device's own announcement latency, from the recovery: a command after the trip is applied at once
    m = link.s
    link.step(link.command(A, counter=0))  # after an expiry any counter is accepted
    link.run(3, A)
    up = [f for f in brake_heartbeats(link, m + 1) if sig(f, "HB_State") == 1]
    if not up:
        raise RuleFailure("watchdog.recovery", "no OPERATIONAL heartbeat after a command with counter 0 "
                          "following an expiry")
    lat = up[0].after - m
    ses.notes["announce_latency"] = lat
    exact = getattr(link.target, "sample_timeout", 0.0) == 0.0 or "lockstep" in link.target.name
    if (d - lat != w) if exact else abs(d - lat - w) > 1:
        raise RuleFailure("watchdog.timing", f"the currents went to zero {d - lat} ms after the last command "
                          f"(its FAULT heartbeat {d} samples after it, announced {lat} sample(s) late as the "
                          f"recovery shows): expected {w} ms" + ("" if exact else " ± 1"))


def r_recovery(link: Link, ses: Session) -> None:
    if "announce_latency" not in ses.notes:
        raise Skip("needs watchdog.timing's expiry first")
    link.run(25, A)
    st = [f for f in link.of("BRAKE_STATUS", link.s - 12) if f.signals is not None]
    if not st or sig(st[-1], "BST_Watchdog") != 0 or not close_to(currents_of(st[-1]), A):
        f = st[-1] if st else None
        raise RuleFailure("watchdog.recovery", "after an expiry, commands from counter 0 on are not applied "
                          f"(status {currents_of(f) if f else None})")


def r_conflict(link: Link, ses: Session) -> None:
    start = link.s
    # a second host 128 counters away from the first, the two taking turns (one frame per sample, so a
    # lockstep device takes each in its own sample): every frame of the second is stale
    n = 2 * S.CONFLICT_WINDOW
    c = 0
    for i in range(n):
        if i % 2 == 0:
            c = link.next_counter()
            link.step(link.proto.brake_cmd(A, c))
        else:
            link.step(link.proto.brake_cmd(A, (c + 128) & 0xFF))
    flagged = [f for f in link.of("BRAKE_STATUS", start + 2 * S.CONFLICT_STALE + 2) if f.signals is not None
               and sig(f, "BST_Faults") & S.F_CONFLICT]
    if not flagged:
        raise RuleFailure("conflict.report", f"two interleaved command streams for {n} samples: no "
                          "BRAKE_STATUS set bit 3 (command conflict)")
    end = link.s
    link.run(S.CONFLICT_WINDOW + 30, A)
    late = [f for f in link.of("BRAKE_STATUS", end + S.CONFLICT_WINDOW + 15) if f.signals is not None
            and sig(f, "BST_Faults") & S.F_CONFLICT]
    if late:
        raise RuleFailure("conflict.report", f"bit 3 (command conflict) still set {late[0].after - end} "
                          "samples after the second stream stopped: expected clear within "
                          f"{S.CONFLICT_WINDOW}")


def r_reboot(link: Link, ses: Session) -> None:
    link.run(5, A)
    s0 = link.s
    why = link.target.reboot()
    if why is not None:
        raise Skip(why)
    ok = run_until(link, lambda: any(sig(f, "HB_State") == 0 for f in link.of("HEARTBEAT_ENC", s0)
                                  if f.signals), 200, A)
    if not ok:
        raise RuleFailure("reboot", "no BOOT heartbeat from the encoder node within 200 samples of the "
                          "reboot")
    boot_enc = [f for f in link.of("ENCODER", s0 + 1) if f.signals and sig(f, "ENC_Status") & S.ENC_REBOOT]
    if not boot_enc or sig(boot_enc[0], "ENC_Counter") != 0:
        raise RuleFailure("reboot", "after the reboot the ENCODER frames do not restart at counter 0 with "
                          "bit 1 (boot) set")
    run_until(link, lambda: any(sig(f, "HB_State") == 0 for f in brake_heartbeats(link, s0 + 1)), 200, A)
    bb = [f for f in brake_heartbeats(link, s0 + 1) if sig(f, "HB_State") == 0]
    if not bb:
        raise RuleFailure("reboot", "no BOOT heartbeat from the brake node after the reboot")
    first = [f for f in link.of("BRAKE_STATUS", bb[0].after) if f.signals is not None][:1]
    zero = (0.0, 0.0, 0.0)
    if not first or sig(first[0], "BST_Watchdog") != 2 or not close_to(currents_of(first[0]), zero, 1e-4):
        seen = (currents_of(first[0]), sig(first[0], "BST_Watchdog")) if first else "no status"
        raise RuleFailure("reboot", "the brake node's first status after its boot does not say WAITING "
                          f"with zero currents ({seen})")

    def operational() -> bool:
        return any(sig(f, "HB_State") == 1 for f in brake_heartbeats(link, bb[0].after))

    up = run_until(link, operational, 300, A)
    hb = [f for f in brake_heartbeats(link, bb[0].after) if sig(f, "HB_State") == 1]
    if not up or sig(hb[0], "HB_Rejected") != 0:
        raise RuleFailure("reboot", "the brake node did not come back OPERATIONAL with its rejected count "
                          "reset to 0 (the commands sent while it booted must be ignored, not rejected)")
    link.run(30, A)
    st = [f for f in link.of("BRAKE_STATUS", link.s - 12) if f.signals is not None]
    if not st or not close_to(currents_of(st[-1]), A):
        raise RuleFailure("reboot", "after its boot the brake node does not apply commands again")
