"""The app of ``haptics bench app``, in its own process: ``python -m tools.bench.app_client PORT``.

A stock ``websockets`` client (no driver.app): subscribed at 1000 Hz, it answers every state
message with a ``set_force`` (so it commands at 1000 Hz too), each with a desired force of its
own (0, 0, −v), v unique among the last 500; the round trip of a command is from its send until
the first state whose ``F_d`` is that force. Driven through stdin, one command a line, so it
exists (imported, idle on a read) before the measurement and costs nothing between segments::

    run SECONDS   → connect, drive, disconnect; prints one JSON line {"rtt_ms": [...], ...}
    quit
"""

from __future__ import annotations

import json
import sys
import time

from websockets.sync.client import connect


def drive(port: int, seconds: float) -> dict:
    sent: dict[float, float] = {}  # commanded −F_z -> when it was sent
    rtt: list[float] = []
    states = commands = 0
    seq = 0
    with connect(f"ws://127.0.0.1:{port}/ws", proxy=None, compression=None) as ws:
        json.loads(ws.recv(10))
        ws.send('{"type": "subscribe", "rate": 1000}')
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = json.loads(ws.recv(5))
            now = time.monotonic()
            if msg["type"] != "state":
                continue
            states += 1
            t0 = sent.pop(-msg["F_d"][2], None)
            if t0 is not None:
                rtt.append((now - t0) * 1e3)
            seq = seq % 500 + 1
            v = seq * 1e-4  # up to 0.05 N: far inside the range, never clamped
            sent[v] = time.monotonic()
            ws.send(f'{{"type": "set_force", "force": [0.0, 0.0, {-v!r}]}}')
            commands += 1
        ws.send('{"type": "release"}')
    return {"rtt_ms": rtt, "states": states, "commands": commands, "seconds": seconds}


def main(argv: list[str]) -> int:
    port = int(argv[0])
    print("ready", flush=True)
    for line in sys.stdin:
        cmd = line.split()
        if not cmd or cmd[0] == "quit":
            break
        if cmd[0] == "run":
            try:
                out = drive(port, float(cmd[1]))
            except Exception as err:  # reported to the bench, which fails with it
                out = {"error": f"{type(err).__name__}: {err}"}
            print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
