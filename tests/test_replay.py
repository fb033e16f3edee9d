"""``haptics replay``: a recorded log, run through the daemon's own decode and ControlStep, gives the
daemon's telemetry estimate sample for sample; the other estimators get their Table 3 rows; lost
and duplicated frames are handled as the daemon handles them; bad logs are one line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from driver.config import parse_config
from driver.daemon import Daemon
from driver.protocol import (
    BrakeCommand,
    EncoderSample,
    NodeIds,
    Truth,
    encode_brake_cmd,
    encode_encoder,
    encode_truth,
)
from estimator.metrics import table3
from estimator.registry import NAMES
from tools.buslog.logread import LogError, host_view, read_frames
from tools.buslog.replay_run import _HALF_LSB, replay
from tools.cli import main
from tools.cli.daemon import CanRecorder
from tools.hil.daemon_run import daemon_config
from tools.hil.device import HilDevice, HilOptions

ROOT = Path(__file__).resolve().parents[1]


def _record(tmp_path: Path, sid: int, observer: str, n: int, suffix: str = ".blf"):
    """The daemon against the lockstep emulator on `virtual`, the bus recorded by a second connection
    (what `haptics daemon --log-can` does on `virtual`); returns (config, telemetry, log, truth)."""
    chan = f"replay-{sid}-{observer}-{os.getpid()}-{suffix[1:]}"
    dev = HilDevice(HilOptions(interface="virtual", channel=chan, timeout=30.0), sid, client=False)
    cfg = parse_config(daemon_config(dev.scenario, observer, lockstep=True, timeout=30.0))
    log = tmp_path / f"run{suffix}"
    dev.open()
    rec = CanRecorder(can.Bus(interface="virtual", channel=chan), log)
    daemon = Daemon(dev.host_bus, cfg, recorders=[rec], status=None)
    dev.start()
    try:
        daemon.run(n_cycles=n)
    finally:
        dev.close()
    return cfg, daemon.telemetry(), log, dev.emulator.truth()


@pytest.mark.parametrize("sid, observer, n", [(1, "momentum", 1500), (4, "jkf_brake", 1500)])
def test_replay_reproduces_the_daemon_sample_for_sample(tmp_path, sid, observer, n) -> None:
    cfg, tel, log, truth = _record(tmp_path, sid, observer, n)
    view = host_view(read_frames(log), NodeIds(cfg.node_base), encoder_bits=cfg.encoder_bits, dt=cfg.dt,
                     stale_limit=cfg.stale_limit)
    c = view.counts
    assert c["lost_samples"] == 0 and c["stale_or_duplicate_encoder_frames"] == 0 and view.has_truth
    k = tel["k"].astype(np.int64)
    np.testing.assert_array_equal(view.k[: len(k)], k)  # the same samples, numbered the same
    rep = replay(view, cfg, observer)
    assert rep.mode == "closed" and rep.step_errors == 0
    rel = np.abs(rep.F_hat[: len(k)] - tel["F_hat"]).max() / np.abs(tel["F_hat"]).max()
    assert rel <= 1e-9
    # the recomputed commands are the ones on the bus for the daemon's n cycles; a sample after them
    # may be answered by its shutdown's zero command (when the recorder logged that frame first)
    ours = view.answered[:n]
    same = np.all(np.abs(rep.current[:n] - view.answer[:n]) <= _HALF_LSB, axis=1)
    assert ours.sum() >= n - 1 and np.all(same[ours])
    eq, answered = rep.commands_reproduced
    assert answered - eq <= int(view.answered[n:].sum()) <= 1  # the tally: only that one may differ
    # the TRUTH frames (1 mN) are the emulator's own record
    np.testing.assert_allclose(view.F_true[:n], truth["F_user"][:n], atol=6e-4)
    # Table 3 of the replay = Table 3 of the daemon's telemetry against the emulator's truth
    own = table3(tel["t"], truth["F_user"][: len(k)], tel["F_hat"])
    got = table3(view.t[: len(k)], view.F_true[: len(k)], rep.F_hat[: len(k)])
    assert got["mean_direction_error_deg"] == pytest.approx(own["mean_direction_error_deg"], rel=0.02)


def test_every_other_estimator_gets_its_table3_rows_and_the_cli_writes_them(tmp_path) -> None:
    cfg, _, log, _ = _record(tmp_path, 4, "jkf_brake", 600)
    cfgfile = tmp_path / "cfg.toml"
    cfgfile.write_text('[scene]\ntype = "profile"\nscenario = 4\n[observer]\nkind = "jkf_brake"\n'
                       '[loop]\nstale_limit = 30.0\nframe_timeout = 30.0\n')
    out = tmp_path / "r.json"
    est = tmp_path / "est.csv"
    assert main(["replay", str(log), "--config", str(cfgfile), "--estimators", ",".join(NAMES),
                 "--json", str(out), "--out", str(est), "--plots", str(tmp_path / "fig")]) == 0
    doc = json.loads(out.read_text())
    rows = {r["estimator"]: r for r in doc["estimators"]}
    assert set(rows) == set(NAMES)
    assert rows["jkf_brake"]["mode"] == "closed" and all(rows[n]["mode"] == "logged" for n in NAMES[:-1])
    for r in rows.values():
        assert r["step_errors"] == 0 and 0 <= r["mean_direction_error_deg"] < 90
        assert r["samples"] >= 600 and "edges_excluded" in r
    assert doc["frames"]["brake_cmd"]["accepted"] >= 600
    head = est.read_text().splitlines()[0].split(",")
    assert "F_hat_ndo_0" in head and "F_true_2" in head and len(est.read_text().splitlines()) == 1 + doc[
        "frames"]["samples"]
    assert (tmp_path / "fig" / "replay.png").stat().st_size > 10_000


def _synthetic(tmp_path: Path, name: str, frames: list[can.Message]) -> Path:
    p = tmp_path / name
    w = can.Logger(str(p))
    for m in frames:
        w(m)
    w.stop()
    return p


def _enc(t: float, counter: int, counts=(1000, -2000, 3000)) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=0x101, is_extended_id=False,
                       data=encode_encoder(EncoderSample(counts, counter, 0)))


def test_lost_and_duplicated_frames_are_counted_and_handled_as_live(tmp_path) -> None:
    frames = []
    t = 100.0
    for c in [0, 1, 2, 2, 3, 6, 7, 5, 8]:  # a duplicate, three lost (4, 5, 6 → 5 comes late), an old one
        frames.append(_enc(t, c))
        frames.append(can.Message(timestamp=t + 1e-4, arbitration_id=0x10F, is_extended_id=False,
                                  data=encode_truth(Truth((0.1 * c, 0.0, 0.0), c))))
        if c != 7:  # the host answers all but sample 7
            frames.append(can.Message(timestamp=t + 2e-4, arbitration_id=0x100, is_extended_id=False,
                                      data=encode_brake_cmd(BrakeCommand((0.01 * c, 0.0, 0.0), c & 0xFF))))
        t += 1e-3
    log = _synthetic(tmp_path, "s.asc", frames)
    view = host_view(read_frames(log), stale_limit=1.0)
    np.testing.assert_array_equal(view.k, [0, 1, 2, 3, 6, 7, 8])  # the counter keeps the time
    np.testing.assert_array_equal(view.delta, [0, 1, 1, 1, 3, 1, 1])
    c = view.counts
    assert c["lost_samples"] == 2 and c["stale_or_duplicate_encoder_frames"] == 2
    # TRUTH by counter; the commands: the duplicate answer (counter 2 again) and the old one are stale
    np.testing.assert_allclose(view.F_true[:, 0], 0.1 * np.array([0, 1, 2, 3, 6, 7, 8]), atol=1e-3)
    assert c["brake_cmd"]["accepted"] == 6 and c["brake_cmd"]["stale"] == 2
    np.testing.assert_allclose(view.command[:, 0], [0.0, 0.01, 0.02, 0.03, 0.06, 0.06, 0.08], atol=1e-9)
    assert view.answered.tolist() == [True, True, True, True, True, False, True]


def test_a_command_unanswered_for_the_watchdog_goes_to_zero(tmp_path) -> None:
    frames, t = [], 5.0
    for c in range(10):
        frames.append(_enc(t, c))
        if c == 1:
            frames.append(can.Message(timestamp=t + 1e-4, arbitration_id=0x100, is_extended_id=False,
                                      data=encode_brake_cmd(BrakeCommand((0.2, 0.1, 0.0), 0))))
        t += 1e-3
    view = host_view(read_frames(_synthetic(tmp_path, "w.blf", frames)), watchdog=5)
    held = view.command[:, 0]
    np.testing.assert_allclose(held, [0, 0.2, 0.2, 0.2, 0.2, 0.2, 0, 0, 0, 0], atol=1e-9)  # zero from 1 + 5


def _bad_logs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    good = _synthetic(tmp_path, "good.blf", [_enc(1.0 + i * 1e-3, i % 256) for i in range(3000)])
    data = good.read_bytes()
    (tmp_path / "trunc.blf").write_bytes(data[: len(data) // 2])
    (tmp_path / "notalog.blf").write_bytes(os.urandom(4096))
    (tmp_path / "text.log").write_text("this is not\na can log\n")
    (tmp_path / "empty.asc").write_text("")
    (tmp_path / "x.foo").write_text("x")
    other = _synthetic(tmp_path, "other.asc",
                       [can.Message(timestamp=1.0, arbitration_id=0x300, data=b"\x01")])
    return {"truncated": (tmp_path / "trunc.blf", "truncated BLF"),
            "not a log": (tmp_path / "notalog.blf", "not a BLF"),
            "text": (tmp_path / "text.log", "cannot read it as a CAN log"),
            "empty": (tmp_path / "empty.asc", "holds no CAN frames"),
            "unknown format": (tmp_path / "x.foo", "cannot read it as a CAN log"),
            "no ENCODER": (other, "no ENCODER frames"),
            "missing": (tmp_path / "nope.blf", "no such file")}


def test_bad_logs_stop_with_one_line_and_write_nothing(tmp_path) -> None:
    for what, (log, text) in _bad_logs(tmp_path).items():
        out = tmp_path / f"{what}.json"
        p = subprocess.run([sys.executable, "-m", "tools.cli", "replay", str(log), "--json", str(out),
                            "--out", str(tmp_path / f"{what}.npz")], capture_output=True, text=True, cwd=ROOT)
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert p.returncode == 1 and len(lines) == 1 and text in lines[0], (what, p.stderr)
        assert str(log.name) in lines[0]
        assert not out.exists() and not (tmp_path / f"{what}.npz").exists()
    with pytest.raises(LogError, match="truncated BLF"):
        read_frames(tmp_path / "trunc.blf")


def test_replay_over_the_hub_with_the_daemon_s_own_log_can(tmp_path) -> None:
    """The acceptance run as a user makes it: `haptics daemon --log-can` and `haptics sim --lockstep`
    in two processes through a hub, then `haptics replay` with the same config."""
    from driver.bus.hub import Hub

    hub = Hub(port=0).start()
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('[scene]\ntype = "profile"\nscenario = 4\n[observer]\nkind = "jkf_rate"\n'
                   '[device]\nheartbeat_timeout = 60.0\n[loop]\nstale_limit = 60.0\nframe_timeout = 60.0\n'
                   'status_every = 0.0\n')
    bus = ["--interface", "socketcand", "--port", str(hub.port), "--channel", hub.channel]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    n = 800
    daemon = subprocess.Popen([sys.executable, "-m", "tools.cli", "daemon", *bus, "--config", str(cfg),
                               "--log-can", str(tmp_path / "run.blf"),
                               "--telemetry", str(tmp_path / "tel.npz"),
                               "--cycles", str(n), "--quiet"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    sim = None
    try:
        first = daemon.stdout.readline()  # printed once its bus and the recorder are up
        assert first.startswith("haptics daemon:"), first
        sim = subprocess.Popen([sys.executable, "-m", "tools.cli", "sim", *bus, "--scenario", "4", "--truth",
                                "--stagger", "--lockstep", "--lockstep-timeout", "60", "--status-every", "0"],
                               cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        out = daemon.communicate(timeout=300)[0]
        assert daemon.returncode == 0, first + out
    finally:
        for p in (daemon, sim):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(30)
        hub.stop()
    time.sleep(0.1)
    js = tmp_path / "r.json"
    assert main(["replay", str(tmp_path / "run.blf"), "--config", str(cfg), "--estimators", "jkf_rate,jkf",
                 "--json", str(js), "--out", str(tmp_path / "est.npz")]) == 0
    with np.load(tmp_path / "tel.npz") as z:
        tel = {k: z[k] for k in z.files}
    with np.load(tmp_path / "est.npz") as z:
        k, F = z["k"], z["F_hat_jkf_rate"]
    rows = np.searchsorted(k, tel["k"].astype(np.int64))
    np.testing.assert_array_equal(k[rows], tel["k"])
    rel = np.abs(F[rows] - tel["F_hat"]).max() / np.abs(tel["F_hat"]).max()
    assert rel <= 1e-9
    rows_doc = {r["estimator"]: r for r in json.loads(js.read_text())["estimators"]}
    eq, answered = rows_doc["jkf_rate"]["commands_reproduced"]
    assert eq >= n and answered - eq <= 3  # all the daemon's; not the closing zeros after its last cycle
    assert rows_doc["jkf"]["mode"] == "logged" and rows_doc["jkf"]["samples"] >= n
