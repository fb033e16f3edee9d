"""Device files (estimator/device_file.py): the defaults round trip, every key sets what it says,
every bad key or value is one line naming it, the lumped convention, and plant overrides."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np
import pytest

from driver.protocol import CURRENT_CMD_MAX, NodeIds
from estimator.device_file import (
    BY_PATH,
    KEYS,
    WIRE_MAX_CURRENT,
    Device,
    DeviceFileError,
    load_device,
    mismatch,
    parse_device,
    plant_params,
    plant_spec,
    to_toml,
)
from estimator.dynamics import Dynamics
from estimator.params import HOME, PAPER, DeviceParams
from estimator.scenario import ScenarioError, parse_scenarios


def test_the_defaults_print_as_a_file_that_parses_back_to_the_paper_device() -> None:
    text = to_toml(Device(), "a header")
    assert text.startswith("# a header")
    d = parse_device(text, "shown.toml")
    assert d.params == PAPER and d.node_base == 0x100
    assert parse_device("").params == PAPER  # every key optional


def test_a_full_file_round_trips_with_every_value_changed() -> None:
    p = replace(PAPER, a=0.061, leg_angles=(1.0, 2.0, -3.0), I_m=1e-5, m_b=0.02, c_d=0.02,
                brake_max_current=0.4, brake_max_torque=0.32, encoder_bits=12,
                encoder_offsets=(0.01, -0.02, 0.03), I_a_lumped=9e-5, m_lumped=0.07, gravity=(0.0, 9.81, 0.0))
    d = parse_device(to_toml(Device(p, 0x230)))
    assert d.node_base == 0x230
    for f in fields(DeviceParams):  # degrees travel with 12 digits
        want = getattr(p, f.name)
        if want is None:
            assert getattr(d.params, f.name) is None, f.name
        else:
            assert getattr(d.params, f.name) == pytest.approx(want, rel=1e-11, abs=1e-14), f.name


def test_every_params_field_is_set_by_some_key() -> None:
    base = Device()
    touched = set()
    for k in KEYS:
        v = k.get(base)
        new = {"bits": 10, "base": 0x200, "current": 0.3}.get(k.check)
        if new is None:
            new = tuple(e + 1.0 for e in v) if isinstance(v, tuple) else (1.0 if v is None else 1.5 * v)
        d = k.set(base, new)
        touched |= {f.name for f in fields(DeviceParams)
                    if getattr(d.params, f.name) != getattr(PAPER, f.name)}
    assert touched == {f.name for f in fields(DeviceParams)}


def test_units_at_the_edges_degrees_and_the_torque_constant() -> None:
    d = parse_device("[geometry]\nleg_angles_deg = [90.0, -30.0, -150.0]\n"
                     "[encoder]\noffsets_deg = [1.0, 0, 0]\n"
                     "[brake]\ntorque_constant = 0.8\nmax_current = 0.25\n")
    assert d.params.leg_angles == pytest.approx((math.pi / 2, -math.pi / 6, -5 * math.pi / 6))
    assert d.params.encoder_offsets[0] == pytest.approx(math.pi / 180)
    assert d.params.brake_max_torque == pytest.approx(0.2) and d.params.brake_max_current == 0.25
    # the order of the two brake keys does not matter
    d2 = parse_device("[brake]\nmax_current = 0.25\ntorque_constant = 0.8\n")
    assert d2.params.brake_max_torque == pytest.approx(0.2)


@pytest.mark.parametrize("text, key", [
    ("[inertia]\nm_b = -0.016", "'inertia.m_b'"),
    ("[inertia]\nI_m = \"big\"", "'inertia.I_m'"),
    ("[inertia]\nmass = 1.0", "'inertia.mass'"),
    ("[links]\na = 1.0", "'links'"),
    ("geometry = 3", "'geometry'"),
    ("[geometry]\na = 0.0", "'geometry.a'"),
    ("[geometry]\nleg_angles_deg = [1.0, 2.0]", "'geometry.leg_angles_deg'"),
    ("[geometry]\ngravity = [0.0, 0.0, nan]", "'geometry.gravity[2]'"),
    ("[damping]\nc_d = -0.01", "'damping.c_d'"),
    ("[brake]\nmax_current = 2.5", "'brake.max_current'"),
    ("[brake]\ntorque_constant = 0", "'brake.torque_constant'"),
    ("[encoder]\nbits = 17", "'encoder.bits'"),
    ("[encoder]\nbits = true", "'encoder.bits'"),
    ("[bus]\nnode_base = 0x105", "'bus.node_base'"),
    ("[inertia]\nm_b = 0.0\nm_c = 0.0", "'inertia'"),
    ("[inertia]\nI_a = -1e-5", "'inertia.I_a'"),
    ("[inertia\n", "not valid TOML"),
])
def test_every_bad_key_or_value_is_one_line_naming_it(text: str, key: str) -> None:
    with pytest.raises(DeviceFileError) as err:
        parse_device(text, "dev.toml")
    msg = str(err.value)
    assert key in msg and msg.startswith("dev.toml") and "\n" not in msg


def test_an_unreadable_file_is_one_line(tmp_path) -> None:
    with pytest.raises(DeviceFileError, match="cannot read device file .*missing.toml"):
        load_device(tmp_path / "missing.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(DeviceFileError, match="bin.toml"):
        load_device(binary)


def test_the_file_checks_are_the_wire_s() -> None:
    assert WIRE_MAX_CURRENT == CURRENT_CMD_MAX
    for base in (0, 0x10, 0x7F0, 0x101, 0x800, -0x10):
        wire_ok = True
        try:
            NodeIds(base)
        except ValueError:
            wire_ok = False
        file_ok = True
        try:
            parse_device(f"[bus]\nnode_base = {base}")
        except DeviceFileError:
            file_ok = False
        assert wire_ok == file_ok, base


def test_lumped_values_replace_the_bodies_in_the_model() -> None:
    d = parse_device("[inertia]\nI_a = 1.0e-4\nm = 0.08\narm_moment = 0.002\nm_b = 0.5\n")
    p = d.params
    assert (p.I_a, p.m, p.arm_gravity_moment) == (1.0e-4, 0.08, 0.002)  # m_b = 0.5 is overridden
    M = Dynamics(p).mass_matrix(HOME)
    Jinv = np.linalg.inv(Dynamics(p).kin.jacobian(HOME))
    np.testing.assert_allclose(M, 1.0e-4 * np.eye(3) + 0.08 * Jinv.T @ Jinv, rtol=1e-12)


def test_a_section_scaled_relatively_scales_the_lumped_model() -> None:
    p = plant_params(PAPER, plant_spec({"inertia": "+15%", "damping": {"c_d": "-20%"}}, "scn"))
    a = PAPER.a
    I_a = 1.15 * (PAPER.I_m + PAPER.m_a * a**2 / 3 + PAPER.m_b * a**2)  # the paper's formulas, by hand
    assert p.I_a == pytest.approx(I_a, rel=1e-12)
    assert p.m == pytest.approx(1.15 * (3 * PAPER.m_b + PAPER.m_c), rel=1e-12)
    assert p.arm_gravity_moment == pytest.approx(1.15 * a * (PAPER.m_a / 2 + PAPER.m_b), rel=1e-12)
    assert p.c_d == pytest.approx(0.008) and p.a == PAPER.a and p.brake_max_torque == PAPER.brake_max_torque
    mm = mismatch(PAPER, p)
    assert mm["model.I_a"]["relative_pct"] == pytest.approx(15.0)
    assert mm["damping.c_d"]["relative_pct"] == pytest.approx(-20.0)
    assert "geometry.a" not in mm and mismatch(PAPER, PAPER) == {}


def test_plant_overrides_absolute_relative_and_their_base(tmp_path) -> None:
    host = replace(PAPER, I_a_lumped=1e-4, m_lumped=0.07)  # e.g. an identified host
    # relative: the lumped values scale too
    p = plant_params(host, plant_spec({"inertia": {"I_a": "+10%", "m": "-10 %"}}, "s"))
    assert p.I_a == pytest.approx(1.1e-4) and p.m == pytest.approx(0.063)
    # an absolute body clears the lumped value it feeds: the truth is the bodies given
    p = plant_params(host, plant_spec({"inertia": {"m_c": 0.02}}, "s"))
    assert p.m == pytest.approx(3 * PAPER.m_b + 0.02) and p.I_a == 1e-4
    # base "paper": the host does not matter
    p = plant_params(host, plant_spec({"base": "paper", "inertia": "+15%"}, "s"))
    assert p.I_a == pytest.approx(1.15 * PAPER.I_a) and p.m_lumped is None
    # base: a device file, relative to the scenario file's folder; gravity follows the run's
    (tmp_path / "truth.toml").write_text("[damping]\nc_d = 0.03\n")
    spec = plant_spec({"base": "truth.toml", "damping": "+10%"}, "s", tmp_path)
    p = plant_params(PAPER.without_gravity(), spec)
    assert p.c_d == pytest.approx(0.033) and p.gravity == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("table, key", [
    ({"inertia": {"m_x": 1.0}}, "'plant.inertia.m_x'"),
    ({"masses": "+10%"}, "'plant.masses'"),
    ({"inertia": {"m_b": -1.0}}, "'inertia.m_b'"),
    ({"inertia": {"m_b": "+-3%"}}, "'inertia.m_b'"),
    ({"geometry": {"leg_angles_deg": "+5%"}}, "'plant.geometry.leg_angles_deg'"),
    ({"inertia": "-100%"}, "'plant.inertia'"),
    ({"bus": {"node_base": 0x200}}, "'plant.bus'"),
    ({"base": "no/such/file.toml"}, "no/such/file.toml"),
    ({"base": 3}, "'plant.base'"),
    ("+15%", "'plant'"),
])
def test_bad_plant_overrides_are_one_line_naming_the_key(table, key) -> None:
    with pytest.raises(DeviceFileError) as err:
        plant_spec(table, "scenario 's'")
    assert key in str(err.value) and "\n" not in str(err.value)


def test_overrides_that_make_the_model_invalid_name_it() -> None:
    with pytest.raises(DeviceFileError, match="'plant.damping.c_d'.*-100 %"):
        plant_spec({"damping": {"c_d": "-150%"}}, "s")
    spec = plant_spec({"inertia": {"m_b": 0.0, "m_c": 0.0}}, "s")  # each fine, together no mass
    with pytest.raises(DeviceFileError, match="'inertia'.*platform mass"):
        plant_params(PAPER, spec)


def test_scenario_files_carry_plant_tables() -> None:
    text = """
[[scenario]]
id = "m"
duration = 1.0
force.z = [{ type = "sine", amplitude = 0.2, frequency = 1.0 }]
plant = { inertia = "+20%", damping = { c_d = 0.005 } }
"""
    (scn,) = parse_scenarios(text, "f.toml")
    assert {k for k, _, _ in scn.plant.overrides} >= {"inertia.m_b", "damping.c_d"}
    bad = text.replace("c_d = 0.005", "c_x = 0.005")
    with pytest.raises(ScenarioError, match="'plant.damping.c_x'"):
        parse_scenarios(bad, "f.toml")


def test_by_path_names_every_key_once() -> None:
    assert len(BY_PATH) == len(KEYS)
