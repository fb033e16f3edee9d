"""Daemon config: the example parses, every bad key/value is named, scenes are the estimator's."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from driver.config import (
    ConfigError,
    DaemonConfig,
    FiniteDifference,
    load_config,
    make_observer,
    make_scene,
    make_velocity,
    parse_config,
    parse_toml,
)
from estimator.imm import AutoIMM
from estimator.kalman import KalmanVelocity
from estimator.observers import NDO
from estimator.params import PAPER
from estimator.scenario import paper_scenarios
from estimator.scenes import ProfileScene, Sphere, Viscous, Wall
from tools.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "driver" / "example_daemon.toml"


def test_example_config_parses_to_the_documented_values() -> None:
    cfg = load_config(EXAMPLE)
    assert (cfg.node_base, cfg.encoder_bits, cfg.firmware) == (0x100, 14, (0, 1, 0))
    assert (cfg.dt, cfg.stale_limit, cfg.frame_timeout) == (0.001, 0.010, 0.002)
    assert cfg.scene == {"type": "profile", "scenario": 3} and cfg.controlled
    assert cfg.observer == "auto"  # the default estimator (estimator/imm.py), a fixed rule
    # momentum with 14-bit encoders behind the Kalman filter: the encoder rule, not the ideal 5000 1/s
    assert dataclasses.replace(cfg, observer="momentum").gain() == 200.0
    v = make_velocity(cfg)
    assert isinstance(v, KalmanVelocity) and v.bits == 14
    scene = make_scene(cfg)
    assert isinstance(scene, ProfileScene)
    assert scene(0.25, (0, 0, 0.11), (0, 0, 0), (0, 0, 0)).F_d == pytest.approx((0.0, 0.0, 0.1))


def test_defaults_are_free_motion_and_the_papers_params() -> None:
    cfg = parse_config({})
    assert cfg == DaemonConfig(source="<dict>")
    assert not cfg.controlled and make_scene(cfg) is None
    assert cfg.params() == PAPER.without_gravity()
    assert isinstance(make_observer(cfg, cfg.params()), AutoIMM)  # the default estimator


def test_scenario_sets_gains_and_free_motion_profile_runs_without_controller() -> None:
    s1 = parse_config({"scene": {"type": "profile", "scenario": 1}, "observer": {"kind": "ndo"}})
    assert not s1.controlled  # S1 has no desired force: like the offline runner, no controller
    obs = make_observer(s1, s1.params())
    assert isinstance(obs, NDO) and obs.gain == paper_scenarios()[1].observer.ndo_gain
    # the paper-like NDO keeps its gain with encoders; the others follow the encoder rule: the 14-bit
    # gain (docs/estimators.md), doubling every two bits
    best = parse_config({"observer": {"kind": "ndo_best"}})
    assert best.gain() == 0.02 and paper_scenarios()[1].observer.ndo_best_gain == 0.4
    mom = {"kind": "momentum"}
    k16 = parse_config({"device": {"encoder_bits": 16}, "observer": mom})
    assert k16.gain() == 400.0
    assert parse_config({"device": {"encoder_bits": 12}, "observer": mom}).gain() == 100.0
    assert parse_config({"observer": {**mom, "gain": 123.0}}).gain() == 123.0
    assert parse_config({"device": {"gravity": True}}).params().gravity == PAPER.gravity


def test_surface_and_viscous_scenes_are_the_estimator_scenes() -> None:
    w = make_scene(parse_config({"scene": {"type": "wall", "point": [0, 0, 0.1], "normal": [0, 0, 2]}}))
    assert isinstance(w, Wall) and w.normal == (0.0, 0.0, 1.0)
    sp = make_scene(parse_config({"scene": {"type": "sphere", "center": [0, 0, 0.11], "radius": 0.02,
                                            "inside": True, "damping": 3.0}}))
    assert isinstance(sp, Sphere) and sp.inside and sp.damping == 3.0
    v = make_scene(parse_config({"scene": {"type": "viscous", "b": 2.0}}))
    assert isinstance(v, Viscous) and v(0, (0, 0, 0.1), (0.1, 0, 0), (0, 0, 0)).F_d == (-0.2, -0.0, -0.0)


def test_finite_difference_stand_in() -> None:
    f = FiniteDifference()
    s = f.init((0.0, 1.0, 2.0))
    s, qd = f.step(s, (0.001, 1.002, 1.997), 1e-3)
    assert qd == pytest.approx((1.0, 2.0, -3.0))
    assert isinstance(make_velocity(parse_config({"velocity": {"filter": "difference"}})), FiniteDifference)


BAD = [
    ({"loop": {"dt": -1}}, "loop.dt", "number > 0"),
    ({"loop": {"dt": "fast"}}, "loop.dt", "finite number"),
    ({"loop": {"stale_limit": 0.0001}}, "loop.stale_limit", "at least one period"),
    ({"loop": {"frame_timeout": 0.0005}}, "loop.frame_timeout", "at least one period"),
    ({"loop": {"rt_priority": 120}}, "loop.rt_priority", "0..99"),
    ({"loop": {"cpu": -1}}, "loop.cpu", "integer"),
    ({"loop": {"spinning": 1}}, "loop.spinning", "unknown"),
    ({"loop": {"spin": 0.002}}, "loop.spin", "less than one period"),
    ({"device": {"node_base": 0x105}}, "device.node_base", "multiple of 0x10"),
    ({"device": {"encoder_bits": 20}}, "device.encoder_bits", "1..16"),
    ({"device": {"firmware": [0, 1]}}, "device.firmware", "[major, minor, patch]"),
    ({"device": {"gravity": "yes"}}, "device.gravity", "true or false"),
    ({"device": {"heartbeat_timeout": 0}}, "device.heartbeat_timeout", "number > 0"),
    ({"velocity": {"filter": "alpha-beta"}}, "velocity.filter", "'kalman', 'difference'"),
    ({"velocity": {"q": -2.0}}, "velocity.q", "number > 0"),
    ({"observer": {"kind": "kalman"}}, "observer.kind", "'ndo', 'ndo_best', 'momentum'"),
    ({"observer": {"gain": 0}}, "observer.gain", "number > 0"),
    ({"scene": {"type": "cube"}}, "scene.type", "'none', 'profile', 'wall', 'sphere', 'viscous'"),
    ({"scene": {"type": "profile"}}, "scene.scenario", "missing"),
    ({"scene": {"type": "profile", "scenario": 9}}, "scene.scenario", "paper scenario id"),
    ({"scene": {"type": "profile", "scenario": [1]}}, "scene.scenario", "integer or a string"),  # fuzz-found
    ({"scene": {"type": "wall", "point": [0, 0, 0.1]}}, "scene.normal", "missing"),
    ({"scene": {"type": "wall", "point": [0, 0], "normal": [0, 0, 1]}}, "scene.point", "3 numbers"),
    ({"scene": {"type": "wall", "point": [0, 0, 0.1], "normal": [0, 0, 0]}}, "scene.normal", "non-zero"),
    ({"scene": {"type": "sphere", "center": [0, 0, 0.1], "radius": -1}}, "scene.radius", "number > 0"),
    ({"scene": {"type": "viscous", "b": 1, "radius": 2}}, "scene.radius", "does not apply"),
    ({"scene": {"type": "viscous"}}, "scene.b", "missing"),
    ({"telemetry": {"path": "out.json"}}, "telemetry.path", ".npz or .csv"),
    ({"telemetry": {"capacity": 3}}, "telemetry.capacity", "64.."),
    ({"controller": {}}, "controller", "unknown"),
    ({"loop": 5}, "loop", "a table"),
]


@pytest.mark.parametrize("doc,key,expected", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_each_bad_key_or_value_is_named_with_what_was_expected(doc, key, expected) -> None:
    with pytest.raises(ConfigError) as e:
        parse_config(doc)
    msg = str(e.value)
    assert f"'{key}" in msg and expected in msg, msg
    assert "\n" not in msg


def test_toml_syntax_and_missing_file_errors_name_the_source(tmp_path) -> None:
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        parse_toml("[loop\ndt = 1", "bad.toml")
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config(tmp_path / "nope.toml")


def test_cli_prints_one_line_naming_the_key_and_exits_2(tmp_path, capsys) -> None:
    cfg = tmp_path / "d.toml"
    cfg.write_text('[observer]\nkind = "kalman"\n')
    assert main(["daemon", "--interface", "virtual", "--channel", "cfg-test", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'observer.kind'" in err[0] and "'momentum'" in err[0]


def test_every_key_is_one_config_field_and_documented_in_the_example() -> None:
    from dataclasses import fields

    from driver.config import _SCENE_KEYS, _SECTIONS, KEYS

    assert {k.field for k in KEYS} <= {f.name for f in fields(DaemonConfig)}
    text = EXAMPLE.read_text()
    section = None
    seen: dict[str, set[str]] = {}
    for line in text.splitlines():
        bare = line.lstrip("# ").split("#")[0].strip()
        if bare.startswith("[") and bare.endswith("]"):
            section = bare[1:-1]
        elif "=" in bare and section is not None:
            seen.setdefault(section, set()).add(bare.split("=")[0].strip())
    for sec, keys in _SECTIONS.items():
        missing = keys - seen.get(sec, set())
        if sec == "scene":  # type-specific keys may be shown inline (e.g. sphere's `center = ...`)
            missing = {k for k in missing if f"{k} =" not in text}
        assert not missing, f"[{sec}] keys not documented in {EXAMPLE.name}: {sorted(missing)}"
    assert set().union(*_SCENE_KEYS.values()) <= _SECTIONS["scene"]
