"""Campaign item: fuzzed frames into the daemon's frame handler and through the bus."""

from __future__ import annotations

import os
import random
import threading
import time

import can

from driver.protocol import (
    DLC_BRAKE_STATUS,
    DLC_ENCODER,
    DLC_HEARTBEAT,
    DLC_TRUTH,
)
from tools.bench.faults.harness import IDS, _chan
from tools.bench.faults.loss import _stop_when, _virtual_pair

# ---------------------------------------------------------------------------------------------------
# fuzz
# ---------------------------------------------------------------------------------------------------
#: what the daemon listens to: ID -> (kind, DLC)
LISTEN = {IDS.encoder: ("encoder", DLC_ENCODER), IDS.truth: ("truth", DLC_TRUTH),
          IDS.brake_status: ("status", DLC_BRAKE_STATUS),
          IDS.heartbeat_encoder: ("hb_encoder", DLC_HEARTBEAT),
          IDS.heartbeat_brake: ("hb_brake", DLC_HEARTBEAT)}
OUTCOMES = ("ignored", "bad", "encoder", "truth", "status", "hb_encoder", "hb_brake")


def fuzz_frames(n: int, seed: int = 0) -> list[can.Message]:
    """``n`` random frames: 90 % on the IDs the daemon listens to (half with their DLC, half with a
    random one, random data; heartbeats often with a valid state byte), the rest on other standard
    IDs (never BRAKE_CMD: the brake node's own fuzz is tests/test_fuzz_frames.py); a few extended,
    remote and error frames among them."""
    rng = random.Random(seed)
    ids = list(LISTEN)
    others = [i for i in range(0x800) if i not in LISTEN and i != IDS.brake_cmd]
    out = []
    for _ in range(n):
        aid = rng.choice(ids) if rng.random() < 0.9 else rng.choice(others)
        spec = LISTEN.get(aid)
        dlc = spec[1] if spec is not None and rng.random() < 0.5 else rng.randint(0, 8)
        data = bytearray(rng.randbytes(dlc))
        if spec is not None and spec[0].startswith("hb") and dlc and rng.random() < 0.5:
            data[0] = rng.randint(0, 2)  # a valid state: the frame decodes, its firmware is random
        r = rng.random()
        ext, rtr, err = r < 0.01, 0.01 <= r < 0.02, 0.02 <= r < 0.025
        out.append(can.Message(arbitration_id=rng.randrange(1 << 29) if ext else aid, is_extended_id=ext,
                               is_remote_frame=rtr, is_error_frame=err, dlc=dlc,
                               data=b"" if rtr else bytes(data)))
    return out


def expected_outcome(msg: can.Message, firmware: tuple[int, int, int] = (0, 1, 0)) -> str:
    """What the host must make of a frame, from the DBC's rules alone (the codec is not used), for
    an identified device: a heartbeat naming an incompatible firmware is a bad frame (one in a
    row: driver/client.py refuses a node only when FW_CONFIRM in a row name the same)."""
    if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
        return "ignored"
    spec = LISTEN.get(msg.arbitration_id)
    if spec is None:
        return "ignored"
    kind, dlc = spec
    d = msg.data
    if len(d) != dlc or (kind.startswith("hb") and d[0] > 2):  # DLC, state 0..2
        return "bad"
    if kind.startswith("hb") and not (d[1] == firmware[0] and (d[2], d[3]) >= firmware[1:]):
        return "bad"
    return kind


def _client_counts(client) -> dict[str, int]:
    c = client.counters()
    return {"frames_rx": c["frames_rx"], "bad": c["bad_frames"], "encoder": c["encoder_frames"],
            "truth": c["truth_frames"], "hb_encoder": client.nodes["encoder"].heartbeats,
            "hb_brake": client.nodes["brake"].heartbeats}


def _check_counts(before: dict, after: dict, want: dict[str, int], n: int) -> dict:
    got = {k: after[k] - before[k] for k in after}
    named = ("bad", "encoder", "truth", "hb_encoder", "hb_brake")
    rest = got["frames_rx"] - sum(got[k] for k in named)  # status frames and ignored ones: no counter
    ok = got["frames_rx"] == n and all(got[k] == want[k] for k in named) \
        and rest == want["status"] + want["ignored"]
    return {"expected": want, "counted": {**{k: got[k] for k in named}, "status+ignored": rest,
                                          "frames_rx": got["frames_rx"]}, "all_counted": ok}


def run_fuzz_direct(n: int = 100_000, seed: int = 11) -> dict:
    """``n`` fuzzed frames into the daemon's frame handler (its client, its truth callback), after a
    valid start (both nodes' heartbeats, one encoder sample)."""
    from driver.config import parse_config
    from driver.daemon import Daemon
    from driver.protocol import EncoderSample, Heartbeat, encode_encoder, encode_heartbeat

    bus, other = _virtual_pair()
    try:
        daemon = Daemon(bus, parse_config({"loop": {"status_every": 0.0}}), status=None, warm_up=False)
        client = daemon.client
        hb = encode_heartbeat(Heartbeat(1, tuple(daemon.cfg.firmware), 0))
        for aid in (IDS.heartbeat_encoder, IDS.heartbeat_brake):
            client.handle(can.Message(arbitration_id=aid, is_extended_id=False, data=hb))
        client.handle(can.Message(arbitration_id=IDS.encoder, is_extended_id=False,
                                  data=encode_encoder(EncoderSample((0, 0, 0), 0, 0))))
        frames = fuzz_frames(n, seed)
        want = dict.fromkeys(OUTCOMES, 0)
        for m in frames:
            want[expected_outcome(m)] += 1
        before = _client_counts(client)
        crashes: dict[str, int] = {}
        t0 = time.perf_counter()
        handle = client.handle
        for m in frames:
            try:
                handle(m)
            except Exception as err:  # noqa: BLE001 — counting them is the point
                name = type(err).__name__
                crashes[name] = crashes.get(name, 0) + 1
        wall = time.perf_counter() - t0
        out = _check_counts(before, _client_counts(client), want, n)
    finally:
        bus.shutdown()
        other.shutdown()
    return {"frames": n, "seed": seed, "crashes": sum(crashes.values()), "crash_types": crashes,
            "us_per_frame": wall / n * 1e6, **out}


def run_fuzz_bus(n: int = 20_000, seed: int = 12, scenario: int = 3, samples: int = 3000) -> dict:
    """Fuzzed frames through the bus while the daemon runs against the emulator (lockstep,
    in-process ``virtual``; the device advances alone after 2 ms without an answer), from the
    moment the daemon has identified both nodes. The device runs until every fuzzed frame is
    sent and at least ``samples`` samples have passed (a lockstep device paced by a fast host
    would otherwise end the run before a slower fuzzer has sent them all)."""
    from driver.config import parse_config
    from driver.daemon import Daemon
    from firmware_sim.emulator import Emulator

    name = f"fuzz-{os.getpid()}-{next(_chan)}"
    dev, host, fz = (can.Bus(interface="virtual", channel=name) for _ in range(3))
    frames = fuzz_frames(n, seed)
    want = dict.fromkeys(OUTCOMES, 0)
    for m in frames:
        want[expected_outcome(m)] += 1
    error = None
    try:
        emu = Emulator(dev, scenario, clock="lockstep", lockstep_timeout=0.002)
        daemon = Daemon(host, parse_config({"scene": {"type": "profile", "scenario": scenario},
                                            "loop": {"status_every": 0.0}}), status=None)
        sent = [0]

        def fuzz() -> None:
            # from the moment both nodes are identified: before, the start-up check refuses the
            # first heartbeat naming an incompatible firmware at once, by design
            nodes = daemon.client.nodes
            end = time.monotonic() + 30.0
            while not (nodes["encoder"].seen and nodes["brake"].seen) and time.monotonic() < end:
                time.sleep(0.001)
            per = max(1, n // samples)  # spread over the run
            for i in range(0, n, per):
                if not emu.running and i:
                    break
                for m in frames[i:i + per]:
                    fz.send(m)
                    sent[0] += 1
                time.sleep(0.0002)
            while emu.running and emu.k < samples and time.monotonic() < end:
                time.sleep(0.001)
            emu.stop()

        emu.start(None)  # until the fuzzer stops it
        th = threading.Thread(target=fuzz, daemon=True)
        th.start()
        _stop_when(emu, daemon, margin=0.1)
        try:
            summary = daemon.run()
        except Exception as err:  # noqa: BLE001 — a crash, reported
            error, summary = repr(err), daemon.summary
        th.join(10)
        emu.stop()
        before = dict.fromkeys(("frames_rx", "bad", "encoder", "truth", "hb_encoder", "hb_brake"), 0)
        c = _client_counts(daemon.client)
        # the device's own frames: all valid; the fuzzer's: as expected
        dev_frames = emu.tx_frames
        node = emu.brake  # samples since the brake node last accepted a command, at the end
        idle_at_end = None if node.last_valid is None else node.n - node.last_valid
    finally:
        for b in (dev, host, fz):
            b.shutdown()
    all_in = c["frames_rx"] == dev_frames + sent[0]
    bad_ok = c["bad"] - before["bad"] == want["bad"] if sent[0] == n else None
    return {"frames": sent[0], "seed": seed, "device_frames": dev_frames, "frames_rx": c["frames_rx"],
            "all_received": all_in, "bad_frames": c["bad"], "bad_expected": want["bad"], "bad_match": bad_ok,
            "crashes": int(error is not None or emu.thread_error is not None), "error": error,
            "cycles": summary.get("cycles"), "step_errors": summary.get("step_errors"),
            "stale_events": summary.get("stale_events"), "samples": emu.k,
            "node_idle_at_end": idle_at_end}
