"""Campaign item: duplicated frames and delay spikes in real time, checked against both ends' logs."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np

from driver.protocol import WATCHDOG_EXPIRED
from firmware_sim.faults import FaultConfig, LinkFaults
from tools.bench.faults.harness import IDS, VERDICTS, Device, HubProcess, ProbeBus, Spike


# ---------------------------------------------------------------------------------------------------
# duplicates and delay spikes (real time)
# ---------------------------------------------------------------------------------------------------
def _daemon_probe(daemon) -> Callable[[], tuple]:
    """What a sent command answers: the client's encoder sample (counter, arrival ns)."""
    c = daemon.client
    return lambda: (c.counter if c.counter is not None else -1, c.arrival_ns)


def _probed_daemon(port: int, scenario: int):
    """(ProbeBus, Daemon) on the hub at ``port`` rendering ``scenario``, its sends probed."""
    from driver.bus.transport import open_bus
    from driver.config import parse_config
    from driver.daemon import Daemon

    dcfg = parse_config({"scene": {"type": "profile", "scenario": scenario},
                         "loop": {"status_every": 0.0}, "device": {"heartbeat_timeout": 10.0}})
    bus = ProbeBus(open_bus(interface="socketcand", port=port))
    daemon = Daemon(bus, dcfg, status=None, owns_bus=True)
    bus.extra = _daemon_probe(daemon)
    return bus, daemon


def run_probed(scenario: int, faults: FaultConfig, spikes: tuple, duration: float) -> tuple:
    """The daemon (probed, here) against the device (another process) on a private hub, for
    ``duration`` s of real time: (the daemon's ProbeBus, the daemon, its summary, the device's
    result)."""
    with HubProcess() as hub:
        bus, daemon = _probed_daemon(hub.port, scenario)
        dev = Device(hub.port, scenario, faults, spikes, duration).start()
        try:
            dev.go()
            summary = daemon.run(duration=duration - 0.05)
            res = dev.result()
        finally:
            dev.close()
    return bus, daemon, summary, res


def _latest_before(times: np.ndarray, t: int) -> int:
    """Index of the last entry of sorted ``times`` at or before ``t`` (−1: none)."""
    return int(np.searchsorted(times, t, side="right")) - 1


def map_commands(node_rx: list[tuple], host_sent: list[tuple]) -> list[int]:
    """For each frame the brake node got: the host's send number of that frame (bytes equal, the
    latest such send before it was received), −1 if the host never sent it."""
    by_data: dict[bytes, list[tuple[int, int]]] = {}
    for i, (t, aid, data, *_) in enumerate(host_sent):
        if aid == IDS.brake_cmd:
            by_data.setdefault(data, []).append((t, i))
    out = []
    for t, _k, _v, data in node_rx:
        sends = by_data.get(data, [])
        j = _latest_before(np.array([s[0] for s in sends], dtype=np.int64), t) if sends else -1
        out.append(sends[j][1] if j >= 0 else -1)
    return out


def stale_by_sequence(seq: Sequence[int], resets: Sequence[bool] | None = None) -> list[bool]:
    """Frames (in arrival order) whose sequence number is not ahead of every earlier one (since the
    last ``resets[i]``: the receiver forgot its history just before frame i)."""
    best, out = -1, []
    for i, s in enumerate(seq):
        if resets is not None and resets[i]:
            best = -1
        out.append(s <= best)
        best = max(best, s)
    return out


def expiries_before(ticks: np.ndarray, rx: list[tuple]) -> list[bool]:
    """Per frame the brake node got: did its watchdog expire (it then forgets the counter) since the
    previous frame? From the node's own sample log, in its own time order."""
    t = ticks[:, 0]
    wd = ticks[:, 5]
    starts = t[1:][(wd[1:] == WATCHDOG_EXPIRED) & (wd[:-1] != WATCHDOG_EXPIRED)]
    out, prev = [], -1.0
    for r in rx:
        out.append(bool(np.any((starts > prev) & (starts < r[0]))))
        prev = r[0]
    return out


def encoder_sequence(device_sent: list[tuple]) -> list[int]:
    """Device sample number of each ENCODER frame the device put on the bus, in bus order,
    unwrapped from the 8-bit counter against the newest sample so far (frames are never more
    than 127 samples late here)."""
    out, newest = [], None
    for _t, aid, data, *_ in device_sent:
        if aid != IDS.encoder:
            continue
        c = data[6]
        if newest is None:
            s = c
        else:
            d = (c - newest) & 0xFF
            s = newest + d if d < 128 else newest + d - 256
        out.append(s)
        newest = s if newest is None else max(newest, s)
    return out


def run_dup_delay(duration: float = 3.0, duplicate: float = 0.02, seed: int = 3,
                  spikes: Sequence[Spike] | None = None, scenario: int = 3) -> dict:
    """Real time: duplicates both ways + delay spikes on each link; counted and checked."""

    if spikes is None:  # one short (below the stale limit) and one long spike per link
        spikes = (Spike("tx", 0.8, 0.004, 0.006), Spike("rx", 1.3, 0.004, 0.006),
                  Spike("tx", 1.8, 0.030, 0.040), Spike("rx", 2.3, 0.030, 0.040))
    cfg = FaultConfig(seed=seed, tx=LinkFaults(duplicate=duplicate), rx=LinkFaults(duplicate=duplicate))
    bus, _, summary, res = run_probed(scenario, cfg, tuple(spikes), duration)
    c = summary["client"]
    # host side: the frames it got are the first ones of the device's send log (the hub keeps the
    # order and loses nothing; the device ran a little longer than the daemon)
    enc_seq = encoder_sequence(res["sent"])[:c["encoder_frames"]]
    host_stale_expected = sum(stale_by_sequence(enc_seq))
    dup_enc = len(enc_seq) - len(set(enc_seq))
    # device side: every frame the brake node got, mapped to the daemon's sends; an expired
    # watchdog forgets the counter history (firmware_sim/brake_node.py), so the rule restarts there
    seq = map_commands(res["rx"], bus.sent)
    verdict = [VERDICTS[v] for _, _, v, _ in res["rx"]]
    unknown = sum(s < 0 for s in seq)
    late = stale_by_sequence(seq, expiries_before(res["ticks"], res["rx"]))
    accepted = [s for s, v in zip(seq, verdict, strict=True) if v == "ok"]
    applied_twice = len(accepted) - len(set(accepted))
    out_of_order = sum(b <= a for a, b in itertools.pairwise(accepted))
    # a copy of a command arrives right after the original: it must never be accepted
    copies = [i for i in range(1, len(seq)) if seq[i] == seq[i - 1] and seq[i] >= 0]
    copies_accepted = sum(verdict[i] == "ok" for i in copies)
    node_stale_expected = sum(v != "ignored" and s for s, v in zip(late, verdict, strict=True))
    st = res["stats"]
    return {
        "duration_s": duration, "duplicate": duplicate, "seed": seed,
        "spikes": [s.__dict__ for s in spikes],
        "cycles": summary["cycles"],
        "injected": res["stats"]["faults"],
        "host_encoder_frames": c["encoder_frames"], "device_encoder_frames_sent": len(enc_seq),
        "host_stale_frames": c["stale_frames"], "host_stale_expected": host_stale_expected,
        "host_duplicate_encoder_frames": dup_enc, "host_resyncs": c["resyncs"],
        "stale_events": summary["stale_events"], "period_jitter_us": summary["period_jitter_us"],
        "node_frames": len(seq), "node_unknown_frames": unknown,
        "node_rejected_stale": st["brake"]["rejected_stale"], "node_stale_expected": node_stale_expected,
        "node_duplicate_copies": len(copies), "duplicate_copies_accepted": copies_accepted,
        "commands_applied_twice": applied_twice, "accepted_out_of_order": out_of_order,
        "node_accepted": st["brake"]["accepted"], "watchdog_trips": st["brake"]["watchdog_trips"],
        "crashed": res["thread_error"] is not None or res["error"] is not None,
        "_enc_seq": enc_seq, "_enc_t": [t for t, aid, *_ in res["sent"] if aid == IDS.encoder],
    }
