"""Campaign item: a scheduled node reboot in real time; time until the daemon controls again."""

from __future__ import annotations

import numpy as np

from firmware_sim.faults import FaultConfig, RebootFaults
from tools.bench.faults.dup_delay import _latest_before, map_commands, run_probed
from tools.bench.faults.harness import _V, IDS


# ---------------------------------------------------------------------------------------------------
# reboot (real time)
# ---------------------------------------------------------------------------------------------------
def answered_post_reboot(host_sent: list[tuple], device_sent: list[tuple], t_reboot: int) -> list[bool]:
    """Per host send: does it answer an encoder sample the device sent after ``t_reboot``? (The
    sample is the device's send of that counter latest before the host received it.)"""
    enc = [(t, data[6]) for t, aid, data, *_ in device_sent if aid == IDS.encoder]
    by_counter: dict[int, list[int]] = {}
    for t, c in enc:
        by_counter.setdefault(c, []).append(t)
    arrays = {c: np.array(ts, dtype=np.int64) for c, ts in by_counter.items()}
    out = []
    for _t, aid, _data, counter, arrival in host_sent:
        ts = arrays.get(counter)
        if aid != IDS.brake_cmd or ts is None:
            out.append(False)
            continue
        j = _latest_before(ts, arrival)
        out.append(j >= 0 and ts[j] >= t_reboot)
    return out


def run_reboot(at: float = 1.0, node: str = "both", duration: float = 2.0, scenario: int = 3) -> dict:
    """A reboot of ``node`` at ``at`` s; the daemon's noticing and resynchronisation, timed."""
    from driver.telemetry import FLAG_RESYNC

    cfg = FaultConfig(reboot=RebootFaults(at=(at,), node=node))
    bus, daemon, summary, res = run_probed(scenario, cfg, (), duration)
    if not res["reboots"]:
        raise RuntimeError("the device did not reboot")
    t_r, k_r = res["reboots"][0][0], res["reboots"][0][1]
    post = answered_post_reboot(bus.sent, res["sent"], t_r)
    first_answer = next((bus.sent[i][0] for i, p in enumerate(post) if p), None)
    seq = map_commands(res["rx"], bus.sent)
    ok = [(r[0], r[1]) for r, s in zip(res["rx"], seq, strict=True)
          if r[2] == _V["ok"] and r[0] >= t_r and s >= 0 and post[s]]
    if not ok:
        raise RuntimeError("no command answering a post-reboot sample was accepted")
    t_ok, k_ok = ok[0]
    tel = daemon.telemetry()
    resync_rows = int(np.sum((tel["flags"].astype(int) & FLAG_RESYNC) != 0))
    ignored = sum(1 for r in res["rx"] if r[2] == _V["ignored"] and r[0] >= t_r)
    return {
        "node": node, "at_s": at,
        "reboot_resync_ms": (t_ok - t_r) / 1e6,
        "reboot_resync_samples": int(k_ok - k_r),
        "reboot_to_first_answer_ms": None if first_answer is None else (first_answer - t_r) / 1e6,
        "reboots_noticed": summary["reboots_noticed"], "client_resyncs": summary["client"]["resyncs"],
        "telemetry_resync_rows": resync_rows, "commands_ignored_while_booting": ignored,
        "stale_events": summary["stale_events"], "cycles": summary["cycles"],
        "crashed": res["thread_error"] is not None or res["error"] is not None,
        "_ticks": res["ticks"], "_t_reboot": t_r, "_t_ok": t_ok,
        "_rx": [(r[0], r[2]) for r in res["rx"]], "_sent_t": [s[0] for s in bus.sent],
    }
