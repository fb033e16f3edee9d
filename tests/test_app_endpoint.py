"""The app endpoint against a lockstep emulator (the ``hil_app`` fixture): what apps see and do.

Lockstep makes every sample reach the daemon, so rates and renderings here are exact in device
time (``state.t``, ``k``); wall-clock behaviour (the stale limit) is checked with margins.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from driver.app import AppError
from driver.telemetry import FLAG_RESYNC

FLOOR = {"type": "wall", "point": [0.0, 0.0, 0.120], "normal": [0.0, 0.0, 1.0]}


def _collect(dev, seconds: float) -> list:
    out, seq, end = [], dev._seq, time.monotonic() + seconds
    while time.monotonic() < end:
        for s in dev.states(dev._rate or 100.0, timeout=5.0):
            if dev._seq != seq:
                out.append(s)
                seq = dev._seq
            break
    return out


def test_hello_names_the_device_and_states_come_at_the_rate_in_device_time(hil_app) -> None:
    h = hil_app.hello
    assert h["type"] == "hello" and h["version"] == 1
    d = h["device"]
    assert d["firmware"]["encoder"] == [0, 1, 0] and d["encoder_bits"] == 14
    # the default estimator, auto (a fixed rule: its gain is its switching probability)
    assert d["estimator"]["kind"] == "auto" and 0 < d["estimator"]["gain"] < 0.01
    assert d["scene"] == {"type": "profile", "scenario": 1} and 10.0 < d["force_limit"] < 12.0
    assert {"t", "x", "xdot", "theta", "F_hat", "F_d", "F_rendered", "currents", "F_hat_std",
            "held"} <= set(h["state_keys"])
    hil_app.subscribe(100.0)
    ks = [s["k"] for s in _collect(hil_app, 1.0)]
    gaps = np.diff(ks)
    # each state is the newest row when it is sent (the loop may be a sample further): 100 Hz on average
    assert len(ks) > 20 and np.median(gaps) == 10 and abs(np.mean(gaps) - 10) < 0.5, gaps


def test_a_wall_pushes_back_along_its_normal_while_the_hand_presses_into_it(hil_app) -> None:
    hil_app.set_scene(FLOOR)
    hil_app.subscribe(200.0)
    got = []
    for s in hil_app.states(200.0):
        got.append(s)
        if s.t > 1.6:
            break
    walls = [s for s in got if s.status["scene"]["type"] == "wall"]
    pressing = [s for s in walls if s["F_true"][2] is not None and s["F_true"][2] < -0.3 and s.x[2] <= 0.1205]
    assert len(pressing) > 20, "the handle never pressed into the floor"
    # the default estimator (auto) says how sure it is: a std per F̂ component, the held joints (0/1)
    std = np.array([s["F_hat_std"] for s in pressing], dtype=float)
    assert np.isfinite(std).all() and (std > 0).all() and (std < 10.0).all()
    assert all(set(s["held"]) <= {0.0, 1.0} and len(s["held"]) == 3 for s in pressing)
    # out of the wall along its normal, about cancelling the 0.4 N push into it; it chatters with the
    # estimate, which a joint held still by its brake hides (the stick-slip of passive rendering)
    fz = np.array([s.F_rendered[2] for s in pressing])
    assert fz.min() > -1e-9 and np.mean(fz > 0.1) > 0.6 and 0.25 < np.median(fz) < 0.6, fz
    # the handle starts below the floor (110 mm) and rises through it (outwards: no force); once
    # above, the wall holds it within a few mm, where free motion would carry it back to ~110 mm
    above = next(i for i, s in enumerate(walls) if s.x[2] > 0.121)
    assert min(s.x[2] for s in walls[above:]) > 0.115


def test_set_force_is_rendered_then_released_when_the_app_goes_quiet(hil_app) -> None:
    hil_app.set_stale_limit(0.2)
    hil_app.subscribe(500.0)
    t_sent = time.monotonic()  # the stale clock starts when the endpoint receives it: later
    hil_app.set_force([0.0, 0.0, -0.3])
    fresh = []
    for s in hil_app.states(500.0):
        if s.status["control"] == "force":
            if s.status["force_stale"]:
                break
            fresh.append(s)
    assert 0.2 <= time.monotonic() - t_sent <= 2.0  # 200 ms stale limit, wall clock (loose above)
    assert fresh and all(f.F_d == (0.0, 0.0, -0.3) for f in fresh)  # rendered until then
    assert s.F_d == (0.0, 0.0, 0.0) and s.currents == (0.0, 0.0, 0.0)


def test_one_controller_at_a_time_and_a_disconnect_releases(hil_app) -> None:
    run = hil_app.hil
    other = run.connect()
    try:
        hil_app.set_scene(type="viscous", b=3.0)
        with pytest.raises(AppError, match="another client .* holds control"):
            other.set_scene(type="none")
        other.set_force([0.0, 0.0, 1.0])  # not waited for: the error comes back anyway
        deadline = time.monotonic() + 5
        while not any("holds control" in e["message"] for e in other.errors):
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert other.state().status["scene"]["type"] == "viscous"  # reading is fine
        assert run.daemon.app_intent.scene["type"] == "viscous"
        hil_app.release()
        other.set_scene(type="viscous", b=1.0)  # free again: the other one takes it
        other.close()  # ... and vanishes: released
        deadline = time.monotonic() + 5
        while run.daemon.app_intent.kind != "release":
            assert time.monotonic() < deadline
            time.sleep(0.01)
    finally:
        other.close()


def test_forces_beyond_the_range_are_clamped_and_said(hil_app) -> None:
    hil_app.send({"type": "set_force", "force": [0.0, 0.0, -100.0], "id": "big"})
    limit = hil_app.hello["device"]["force_limit"]
    deadline = time.monotonic() + 5
    while not hil_app.errors:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    e = hil_app.errors[-1]
    assert e["id"] == "big" and e["applied"] and "clamped" in e["message"]
    for s in hil_app.states(500.0):
        if s.status["control"] == "force":
            break
    assert s.F_d[2] == pytest.approx(-limit) and s.F_d[:2] == (0.0, 0.0)


def test_switching_from_free_motion_resyncs_once_and_between_scenes_not_at_all(hil_app) -> None:
    run = hil_app.hil
    hil_app.set_scene(type="viscous", b=2.0)
    hil_app.subscribe(500.0)
    t0 = hil_app.state().t
    hil_app.set_scene(FLOOR)
    hil_app.set_force([0.0, 0.0, 0.0])
    for s in hil_app.states(500.0):
        if s.t > t0 + 0.3:
            break
    tel = run.daemon.telemetry()
    resyncs = np.flatnonzero(tel["flags"].astype(int) & FLAG_RESYNC)
    assert len(resyncs) == 2, tel["t"][resyncs]  # the first sample, and free → controlled
    assert tel["t"][resyncs[1]] > 0.0


@pytest.mark.parametrize("scene, words", [
    ({"type": "wall", "point": [0, 0, 0.1]}, "'scene.normal' is missing"),
    ({"type": "wall", "point": [0, 0, 0.1], "normal": [0, 0, 0]}, "non-zero"),
    ({"type": "sphere", "center": [0, 0, 0.1], "radius": -1}, "scene.radius"),
    ({"type": "viscous", "b": -1.0}, "scene.b"),
    ({"type": "teleport"}, "scene.type"),
    ({"type": "profile", "scenario": 1, "scenario_file": "/etc/passwd"}, "not accepted"),
    ({"type": "viscous", "b": 1, "colour": "red"}, "scene.colour"),
])
def test_bad_scenes_are_refused_with_the_key(hil_app, scene, words) -> None:
    with pytest.raises(AppError, match=words.replace("(", r"\(")):
        hil_app.set_scene(scene)
    assert hil_app.hil.daemon.app_intent is None  # nothing reached the loop


def test_the_client_refuses_nan_before_sending(hil_app) -> None:
    with pytest.raises(ValueError, match="JSON"):
        hil_app.set_force([float("nan"), 0.0, 0.0])


def test_the_asyncio_client_does_the_same(hil_app) -> None:
    import asyncio

    from driver.app import connect_async

    async def main() -> tuple:
        async with await connect_async("127.0.0.1", hil_app.hil.port) as dev:
            await dev.set_scene(type="viscous", b=4.0)
            n = 0
            async for s in dev.states(200):
                n += 1
                if n == 5:
                    return dev.hello["type"], s.status["scene"], s.status["in_control"]

    kind, scene, mine = asyncio.run(main())
    assert kind == "hello" and scene["type"] == "viscous" and scene["b"] == 4.0 and mine


def test_the_dashboard_and_its_files_are_served_and_nothing_else(hil_app) -> None:
    import http.client

    def get(path: str, host: str | None = None) -> tuple[int, str, bytes]:
        c = http.client.HTTPConnection("127.0.0.1", hil_app.hil.port, timeout=5)
        c.request("GET", path, headers={"Host": host} if host else {})
        r = c.getresponse()
        return r.status, r.getheader("Content-Type", ""), r.read()

    status, ctype, body = get("/")
    assert status == 200 and ctype.startswith("text/html") and b"app.js" in body
    assert get("/app.js")[:2] == (200, "text/javascript; charset=utf-8")
    assert get("/style.css")[0] == 200 and get("/nope")[0] == 404 and get("/../setup.py")[0] == 404
    assert get("/", host="evil.example:80")[0] == 403  # DNS rebinding: another host name


def test_other_origins_and_wrong_tokens_are_refused(hil_options) -> None:
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from tools.hil.app_run import AppRun

    with AppRun(hil_options, 1, token="s3cret") as run:
        url = f"ws://127.0.0.1:{run.port}/ws"
        for suffix in ("", "?token=wrong"):
            with pytest.raises(InvalidStatus) as err:
                connect(url + suffix, proxy=None)
            assert err.value.response.status_code == 401
        with connect(url, proxy=None, additional_headers={"Authorization": "Bearer s3cret"}) as ws:
            assert json.loads(ws.recv(5))["type"] == "hello"
        with connect(url + "?token=s3cret", proxy=None) as ws:
            assert json.loads(ws.recv(5))["type"] == "hello"
    with AppRun(hil_options, 1) as run:
        url = f"ws://127.0.0.1:{run.port}/ws"
        with pytest.raises(InvalidStatus) as err:
            connect(url, proxy=None, origin="http://evil.example")
        assert err.value.response.status_code == 403
        with connect(url, proxy=None, origin=f"http://127.0.0.1:{run.port}") as ws:  # the dashboard's own
            assert json.loads(ws.recv(5))["type"] == "hello"


def test_a_non_loopback_host_needs_a_token() -> None:
    from driver.app.bridge import AppBridge, AppConfigError

    class FakeDaemon:
        app = object()

    with pytest.raises(AppConfigError, match="not a loopback address.*--app-token"):
        AppBridge(FakeDaemon(), "0.0.0.0", 0)  # type: ignore[arg-type]
    AppBridge(FakeDaemon(), "0.0.0.0", 0, token="t")  # type: ignore[arg-type]  # with a token: fine


def test_the_wall_example_runs_against_a_daemon_and_prints_the_push(hil_app) -> None:
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, str(root / "examples" / "app_wall.py"), "--port", str(hil_app.hil.port),
           "--seconds", "1.5"]
    out = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = [x for x in out.stdout.splitlines() if x.strip()[:1].isdigit()]
    assert len(lines) >= 10 and any("pushing" in x for x in lines), out.stdout
    assert hil_app.hil.daemon.app_intent.kind == "release"  # it released when it ended


def test_a_dead_endpoint_process_releases_the_brakes_and_the_loop_goes_on(hil_app) -> None:
    run = hil_app.hil
    hil_app.set_scene(type="viscous", b=3.0)
    deadline = time.monotonic() + 10
    while run.daemon.app_intent is None or run.daemon.app_intent.kind != "scene":
        assert time.monotonic() < deadline
        time.sleep(0.01)
    run.server.proc.kill()  # the endpoint process dies; the daemon's bridge notices
    while run.daemon.app_intent.kind != "release":
        assert time.monotonic() < deadline, "the scene outlived its endpoint"
        time.sleep(0.01)
    assert run.server.lost
    c0 = run.daemon.cycles
    time.sleep(0.2)
    assert run.daemon.cycles > c0 and run.daemon.step_errors == 0 and run.error is None
