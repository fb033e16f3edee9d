"""10⁴ random messages to the app endpoint: 0 crashes, every one answered, the loop unaffected.

Each message is one of: random bytes or text, random JSON values, or an object of the contract
with random keys and values (valid ones among them). Every JSON object carries an ``id``, so
a message that is acted on is answered too (``ack``/``pong``), not only the rejected ones
(``error``): one answer per message, checked in order. A second client stays subscribed through
it all and must keep receiving states.
"""

from __future__ import annotations

import json
import random
import time

from websockets.sync.client import connect

from tools.hil.app_run import AppRun

N = 10_000
TYPES = ["subscribe", "unsubscribe", "set_force", "set_scene", "release", "set_stale_limit", "ping", "warp",
         ""]
SCENES = ["wall", "sphere", "viscous", "none", "profile", "teleport"]


def _value(rng: random.Random, depth: int = 0):
    pick = rng.randrange(10 if depth < 2 else 6)
    if pick == 0:
        return rng.uniform(-1e3, 1e3)
    if pick == 1:
        return rng.choice([0, 1, -1, 10**400, 1e308, 0.1, 1000, 1001, 0.002, 20])
    if pick == 2:
        return rng.choice([True, False, None])
    if pick == 3:
        return "".join(rng.choice("abc{}[]\"\\\u00e9\u2603 ") for _ in range(rng.randrange(8)))
    if pick == 4:
        return rng.choice(["NaN", "Infinity", "wall", "none"])
    if pick == 5:
        return [rng.uniform(-20, 20) for _ in range(rng.choice([0, 1, 2, 3, 3, 3, 4]))]
    if pick in (6, 7):
        return [_value(rng, depth + 1) for _ in range(rng.randrange(5))]
    return {rng.choice(["type", "point", "normal", "b", "x"]): _value(rng, depth + 1) for _ in range(3)}


def _scene(rng: random.Random) -> dict:
    t = rng.choice(SCENES)
    s: dict = {"type": t}
    for key in rng.sample(["point", "normal", "center", "radius", "inside", "b", "scenario", "margin",
                           "damping", "normal_weight", "colour"], rng.randrange(4)):
        s[key] = _value(rng)
    if t == "wall" and rng.random() < 0.5:
        s.update(point=[0.0, 0.0, rng.uniform(0.09, 0.13)], normal=[rng.uniform(-1, 1) for _ in range(3)])
    if t == "viscous" and rng.random() < 0.5:
        s["b"] = rng.uniform(0, 10)
    return s


def message(rng: random.Random, i: int) -> tuple[str | bytes, str | None]:
    """One fuzz message and the id its answer must carry (None: no JSON object, or mangled text).
    Its JSON objects always carry the id ``f<i>``."""
    r = rng.random()
    if r < 0.05:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(40))), None
    if r < 0.12:
        return "".join(chr(rng.randrange(32, 0x2FFF)) for _ in range(rng.randrange(30))), None
    if r < 0.18:
        return json.dumps(_value(rng)), None
    doc: dict = {"type": rng.choice(TYPES)}
    kind = doc["type"]
    if kind == "set_force":
        doc["force"] = _value(rng) if rng.random() < 0.4 else [rng.uniform(-15, 15) for _ in range(3)]
    elif kind == "subscribe":
        doc["rate"] = _value(rng) if rng.random() < 0.4 else rng.uniform(1, 1000)
    elif kind == "set_scene":
        doc["scene"] = _scene(rng) if rng.random() < 0.8 else _value(rng)
    elif kind == "set_stale_limit":
        doc["stale_limit"] = _value(rng) if rng.random() < 0.4 else rng.uniform(0.002, 10)
    if rng.random() < 0.1:
        doc[rng.choice(["force", "rate", "extra", "scene"])] = _value(rng)
    text = json.dumps({**doc, "id": f"f{i}"}, allow_nan=True)
    if rng.random() < 0.03:  # the JSON text itself mangled
        cut = rng.randrange(len(text))
        return text[:cut] + rng.choice(["", "}", "NaN", "\x00", "]]"]) + text[cut + 1:], None
    return text, f"f{i}"


def test_ten_thousand_random_messages_are_all_answered_and_the_loop_goes_on(hil_options) -> None:
    rng = random.Random(20)
    with AppRun(hil_options, 1, server_kw={"message_rate": 1e9}) as run:
        url = f"ws://127.0.0.1:{run.port}/ws"
        watcher = run.connect()
        watcher.subscribe(50.0)
        answered = {"error": 0, "ack": 0, "pong": 0}
        with connect(url, proxy=None, max_size=1 << 22) as ws:
            assert json.loads(ws.recv(10))["type"] == "hello"
            for i in range(N):
                raw, want = message(rng, i)
                ws.send(raw)
                while True:  # skip states/stats (subscribe may be among the messages)
                    reply = json.loads(ws.recv(10))
                    if reply["type"] in answered:
                        break
                    assert reply["type"] in ("state", "stats"), reply
                answered[reply["type"]] += 1
                if want is not None:
                    assert reply.get("id") == want, (raw, reply)
                if reply["type"] == "error":
                    assert reply["message"] and "internal error" not in reply["message"], (raw, reply)
        assert sum(answered.values()) == N
        assert answered["error"] > N / 3 and answered["ack"] > N / 20  # both kinds were exercised
        t0 = watcher.state().t
        time.sleep(0.3)
        assert watcher.state().t > t0  # the watcher still gets states: the endpoint and the loop run
        watcher.close()
        d = run.daemon
        assert d.step_errors == 0 and d.mode.value == "running" and run.error is None
