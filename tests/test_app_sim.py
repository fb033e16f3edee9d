"""Acceptance: a stock ``websockets`` client, written from the message list alone (no driver.app),
against ``haptics daemon`` running on ``haptics sim`` in real time (two processes, loopback only).

S1's hand pushes ±0.4 N on z (1 Hz square) in free motion: the handle rises to ~143 mm during
the push up and comes back down to ~110 mm during the push down. A floor at z = 120 mm with
normal +z is reached on the way down, when the hand presses into it: F_rendered must then point
along +z (pushing back).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import free_port
from websockets.sync.client import connect

from driver.bus.hub import hub_is_listening

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
FLOOR = {"type": "wall", "point": [0.0, 0.0, 0.120], "normal": [0.0, 0.0, 1.0]}


def _haptics(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _stop(p: subprocess.Popen) -> str:
    if p.poll() is None:
        p.terminate()
    try:
        return p.communicate(timeout=20)[0] or ""
    except subprocess.TimeoutExpired:
        p.kill()
        return p.communicate()[0] or ""


@pytest.fixture
def sim_and_daemon(tmp_path):
    """`haptics sim` (real time, S1, TRUTH frames, its own hub) and `haptics daemon` with its endpoint."""
    hub_port, app_port = free_port(), free_port()
    sim = _haptics("sim", "--port", str(hub_port), "--start-hub", "--scenario", "1", "--truth",
                   "--status-every", "0")
    procs = [sim]
    try:
        end = time.monotonic() + 30
        while not hub_is_listening(hub_port, timeout=0.2):
            assert sim.poll() is None and time.monotonic() < end, f"the emulator did not start: {_stop(sim)}"
            time.sleep(0.05)
        stats = tmp_path / "stats.json"
        daemon = _haptics("daemon", "--port", str(hub_port), "--app-port", str(app_port),
                          "--status-every", "0", "--stats-json", str(stats))
        procs.append(daemon)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(daemon.stdout), daemon=True)  # type: ignore[arg-type]
        reader.start()
        while not any("apps at" in x for x in lines):
            assert daemon.poll() is None and time.monotonic() < end, "".join(lines)
            time.sleep(0.05)
        assert any(f"ws://127.0.0.1:{app_port}/ws" in x for x in lines)

        def finish() -> dict:
            """SIGTERM the daemon (exit 0 expected); its exit statistics."""
            daemon.terminate()
            daemon.wait(20)
            reader.join(10)
            assert daemon.returncode == 0, "".join(lines)
            # the endpoint's process shares the daemon's stderr: its exit must be quiet too (it once
            # printed SharedMemory.__del__'s BufferError)
            assert not any("Traceback" in x or "Exception ignored" in x for x in lines), "".join(lines)
            return json.loads(stats.read_text())

        yield f"ws://127.0.0.1:{app_port}/ws", finish
    finally:
        for p in reversed(procs):
            _stop(p)


def _states(ws, seconds: float, stats: list | None = None) -> list[tuple[float, dict]]:
    """(arrival time, message) of every state message for ``seconds`` of wall time (and the stats
    messages into ``stats``)."""
    out, end = [], time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        try:
            msg = json.loads(ws.recv(left))
        except TimeoutError:
            break
        if msg["type"] == "state":
            out.append((time.monotonic(), msg))
        elif msg["type"] == "stats" and stats is not None:
            stats.append(msg)
    return out


def _when_running(url: str) -> None:
    """Until the loop has heard the device (the endpoint is up before: its hello says so) and runs."""
    end = time.monotonic() + 30
    while True:
        with connect(url, proxy=None, open_timeout=10) as ws:
            hello = json.loads(ws.recv(10))
            if hello["device"]["firmware"]["encoder"] is not None:
                ws.send('{"type": "subscribe", "rate": 10}')
                if _states(ws, 1.0):
                    return
        assert time.monotonic() < end, "the daemon never ran"
        time.sleep(0.2)


def test_a_stock_websockets_client_reads_commands_and_is_released_when_silent(sim_and_daemon) -> None:
    url, _ = sim_and_daemon
    _when_running(url)
    with connect(url, proxy=None, open_timeout=10) as ws:
        hello = json.loads(ws.recv(10))
        assert hello["type"] == "hello" and hello["version"] == 1
        dev = hello["device"]
        assert dev["encoder_bits"] == 14 and dev["estimator"]["kind"] == "auto"
        assert dev["firmware"]["encoder"] == [0, 1, 0] and {"workspace", "scene"} <= set(dev)

        # 200 Hz: 200 ± 20 state messages per second of wall time, each with the contract's keys
        ws.send(json.dumps({"type": "subscribe", "rate": 200}))
        _states(ws, 0.5)  # settle
        stats: list = []
        got = _states(ws, 2.5, stats)
        assert len(got) > 10 and stats
        wall = got[-1][0] - got[0][0]
        device = got[-1][1]["t"] - got[0][1]["t"]
        per_wall, per_device = (len(got) - 1) / wall, (len(got) - 1) / device
        loop_hz = float(np.median([m["rate_hz"] for m in stats]))  # rows the loop wrote per wall second
        if loop_hz >= 950 and device / wall >= 0.95:  # the loop and the emulator kept 1 kHz
            assert 180 <= per_wall <= 220 and 180 <= per_device <= 220, (per_wall, per_device)
        else:  # a machine too loaded (other jobs): no more states than rows; say so, do not flake
            expect = min(200.0, loop_hz * wall / device)
            assert 0.85 * expect <= per_device <= 220, (per_device, expect)
            warnings.warn(f"loop at {loop_hz:.0f} Hz, emulator at {device / wall:.2f}× real time: "
                          f"{per_wall:.0f} state messages per wall second", stacklevel=1)
        s = got[-1][1]
        for key in ("x", "xdot", "theta", "F_hat", "F_d", "F_rendered", "currents"):
            assert len(s[key]) == 3 and all(isinstance(v, float) for v in s[key]), key
        assert isinstance(s["t"], float) and isinstance(s["status"], dict)

        # a floor the handle reaches: while the hand presses into it, F_rendered pushes back along +z
        ws.send(json.dumps({"type": "set_scene", "scene": FLOOR, "id": "floor"}))
        got = _states(ws, 2.5)
        assert any(m.get("type") == "state" and m["status"]["scene"]["type"] == "wall" for _, m in got)
        pressing = [m for _, m in got if m["F_true"][2] is not None and m["F_true"][2] < -0.3
                    and m["x"][2] <= 0.1205]
        assert pressing, "the handle never pressed into the floor"
        back = [m for m in pressing if m["F_rendered"][2] > 0.2]  # out of the wall, along its normal
        assert len(back) >= 0.5 * len(pressing), [m["F_rendered"] for m in pressing]

        # set_force streamed while the brakes work, then silence: brakes released within 150 ms
        last = None
        end = time.monotonic() + 3.0
        braking = False
        while time.monotonic() < end and not braking:
            ws.send(json.dumps({"type": "set_force", "force": [0.0, 0.0, -1.0]}))
            last = time.monotonic()
            for _, m in _states(ws, 0.01):
                braking |= max(m["currents"]) > 1e-3 and not m["status"]["force_stale"]
        assert braking, "the brakes never worked on the app's force"
        after = _states(ws, 0.4)
        released = [t for t, m in after if m["status"]["force_stale"] and max(m["currents"]) == 0.0]
        assert released, "the stale force was never released"
        if loop_hz >= 950:
            assert released[0] - last <= 0.150, released[0] - last
        else:  # a loaded machine: the states themselves come late (the loop checks every cycle)
            assert released[0] - last <= 0.5, released[0] - last
            warnings.warn(f"loop at {loop_hz:.0f} Hz: brakes released {1e3 * (released[0] - last):.0f} ms "
                          "after the last set_force", stacklevel=1)
        assert all(max(m["currents"]) == 0.0 for t, m in after if t >= released[0])


def test_bad_input_through_the_cli_daemon_is_answered_and_the_loop_goes_on(sim_and_daemon) -> None:
    url, finish = sim_and_daemon
    _when_running(url)
    with connect(url, proxy=None, open_timeout=10) as ws:
        json.loads(ws.recv(10))
        bad = ("{", "[1, 2]", '{"type": "warp"}', '{"type": "set_force", "force": [1, 2]}',
               '{"type": "set_force", "force": [NaN, 0, 0]}', '{"type": "subscribe"}')
        for raw in bad:
            ws.send(raw)
            msg = json.loads(ws.recv(5))
            assert msg["type"] == "error" and msg["message"], raw
    s = finish()
    assert s["step_errors"] == 0 and s["cycles"] > 100
