"""The app of ``haptics bench app``, in its own process: ``python -m tools.bench.app_client PORT SCENARIO``.

A stock ``websockets`` client (no driver.app), connected for the whole bench and idle between its
segments. In a segment it subscribes at 1000 Hz and answers every state message with a
``set_force`` (so it commands at 1000 Hz too): the scenario's own desired force at the state's
time (what the daemon renders without the app, so the loop's work is the same with and without
it), plus an offset unique among the last 500 commands (≤ 50 µN) to find it again; the round
trip of a command is from its send until the first state whose ``F_d`` is that force. At the
end of a segment it sets the daemon's scene back to the scenario's profile and unsubscribes.
Driven through stdin, one command a line::

    run SECONDS   → drive; prints one JSON line {"rtt_ms": [...], "states", "commands"}
    burn SECONDS DUTY → no app: JSON work for DUTY of every millisecond (the control experiment:
                    CPU load off the loop's CPU, without the endpoint); prints {"rtt_ms": [], ...}
    quit
"""

from __future__ import annotations

import json
import sys
import time

from websockets.sync.client import connect

from estimator.scenario import paper_scenarios


def drive(ws, scenario: int, seconds: float) -> dict:
    desired = paper_scenarios()[scenario].desired
    sent: dict[float, float] = {}  # commanded F_z -> when it was sent
    rtt: list[float] = []
    states = commands = seq = 0
    ws.send('{"type": "subscribe", "rate": 1000}')
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = json.loads(ws.recv(5))
        now = time.monotonic()
        if msg["type"] != "state":
            continue
        states += 1
        t0 = sent.pop(msg["F_d"][2], None)
        if t0 is not None:
            rtt.append((now - t0) * 1e3)
        seq = seq % 500 + 1
        fx, fy, fz = (float(v) for v in desired(msg["t"] + 0.001))
        fz = round(fz, 4) + seq * 1e-7  # unique among the commands in flight
        sent[fz] = time.monotonic()
        ws.send(json.dumps({"type": "set_force", "force": [fx, fy, fz]}))
        commands += 1
        if len(sent) > 1000:  # commands a state never reflected (superseded in one cycle)
            sent.clear()
    back = {"type": "set_scene", "scene": {"type": "profile", "scenario": scenario}, "id": "back"}
    ws.send(json.dumps(back))
    ws.send('{"type": "unsubscribe"}')
    while json.loads(ws.recv(5)).get("id") != "back":
        pass
    return {"rtt_ms": rtt, "states": states, "commands": commands, "seconds": seconds}


def burn(seconds: float, duty: float) -> dict:
    """Python work like an app's (JSON both ways) for ``duty`` of each ms, idle the rest."""
    state = {"type": "state", "t": 0.0, **{k: [0.1, 0.2, 0.3] for k in ("x", "xdot", "theta", "F_hat", "F_d",
                                                                      "F_rendered", "currents", "F_true")}}
    end = time.monotonic() + seconds
    while (now := time.monotonic()) < end:
        stop = now + duty * 1e-3
        while time.monotonic() < stop:
            json.loads(json.dumps(state))
        time.sleep(max(0.0, (1.0 - duty) * 1e-3))
    return {"rtt_ms": [], "states": 0, "commands": 0, "seconds": seconds}


def main(argv: list[str]) -> int:
    port, scenario = int(argv[0]), int(argv[1])
    with connect(f"ws://127.0.0.1:{port}/ws", proxy=None, compression=None) as ws:
        json.loads(ws.recv(10))
        print("ready", flush=True)
        for line in sys.stdin:
            cmd = line.split()
            if not cmd or cmd[0] == "quit":
                break
            if cmd[0] in ("run", "burn"):
                try:
                    out = (drive(ws, scenario, float(cmd[1])) if cmd[0] == "run"
                           else burn(float(cmd[1]), float(cmd[2])))
                except Exception as err:  # reported to the bench, which fails with it
                    out = {"error": f"{type(err).__name__}: {err}"}
                print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
