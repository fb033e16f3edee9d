"""The app message contract's checks (driver/app/messages.py) and the state message's JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from driver.app import messages as m
from driver.app.state import StateView, state_message
from driver.telemetry import TelemetryRing, row_writer


@pytest.mark.parametrize("raw, words", [
    ("{", "not valid JSON"),
    ("", "not valid JSON"),
    ("[1, 2, 3]", "JSON object"),
    ('"set_force"', "JSON object"),
    ("{}", "unknown message type"),
    ('{"type": 3}', "unknown message type"),
    ('{"type": "warp"}', "unknown message type"),
    ('{"type": "set_force"}', "missing key 'force'"),
    ('{"type": "set_force", "force": [1, 2]}', "3 numbers, got 2"),
    ('{"type": "set_force", "force": [1, 2, 3, 4]}', "3 numbers, got 4"),
    ('{"type": "set_force", "force": "up"}', "list of 3 numbers"),
    ('{"type": "set_force", "force": [1, true, 3]}', "3 finite numbers"),
    ('{"type": "set_force", "force": [NaN, 0, 0]}', "NaN is not a JSON number"),
    ('{"type": "set_force", "force": [Infinity, 0, 0]}', "Infinity is not a JSON number"),
    ('{"type": "set_force", "force": [1e999, 0, 0]}', "3 finite numbers"),
    ('{"type": "set_force", "force": [1' + "0" * 400 + ', 0, 0]}', "3 finite numbers"),
    ('{"type": "set_force", "force": [0, 0, 1], "extra": 1}', "unknown key 'extra'"),
    ('{"type": "subscribe", "rate": 0}', "rate must be a number 1..1000"),
    ('{"type": "subscribe", "rate": 1001}', "rate must be a number 1..1000"),
    ('{"type": "subscribe", "rate": "fast"}', "rate must be a number"),
    ('{"type": "set_scene", "scene": "wall"}', "scene must be an object"),
    ('{"type": "set_stale_limit", "stale_limit": 0.001}', "stale_limit must be a number 0.002..10"),
    ('{"type": "release", "id": {"a": 1}}', "id must be a string"),
    ("[" * 100000 + "]" * 100000, "not valid JSON"),
])
def test_every_bad_message_is_rejected_with_a_reason(raw: str, words: str) -> None:
    r = m.parse(raw)
    assert isinstance(r, m.Rejected), r
    assert words in r.message


def test_binary_frames_are_rejected() -> None:
    assert "binary frame" in m.parse(b'{"type": "release"}').message


def test_good_messages_parse_to_commands_with_their_ids() -> None:
    assert m.parse('{"type": "subscribe", "rate": 200}') == m.Command("subscribe", 200.0, None)
    assert m.parse('{"type": "set_force", "force": [0, 0, -1.5], "id": 7}') == \
        m.Command("set_force", (0.0, 0.0, -1.5), 7)
    c = m.parse('{"type": "set_scene", "scene": {"type": "viscous", "b": 2}, "id": "s1"}')
    assert c == m.Command("set_scene", {"type": "viscous", "b": 2}, "s1")
    assert m.parse('{"type": "release"}') == m.Command("release", None, None)
    # a rejected message keeps its id when the id itself is fine
    assert m.parse('{"type": "set_force", "force": [1], "id": "x"}').id == "x"


def test_forces_beyond_the_range_are_scaled_down_along_their_direction() -> None:
    f, clamped = m.clamp_force((30.0, 0.0, 40.0), 10.0)
    assert clamped and math.isclose(math.hypot(*f), 10.0) and math.isclose(f[2] / f[0], 40 / 30)
    assert m.clamp_force((1.0, 2.0, 2.0), 10.0) == ((1.0, 2.0, 2.0), False)


def test_state_messages_are_valid_json_with_null_for_nan_and_carry_new_fields() -> None:
    from driver.telemetry import FIELDS

    fields = (*FIELDS, ("tau_later", 3))  # a quantity a later issue adds: no change in the endpoint
    ring = TelemetryRing(64, fields)
    write = row_writer(ring)
    vals = {name: (float(i),) * w if w > 1 else float(i) for i, (name, w) in enumerate(fields)}
    vals["F_true"] = (math.nan,) * 3
    write(**vals)
    vals2 = dict(vals, F_true=(math.nan,) * 3, t=0.5, k=500.0, tau_later=(0.1, 0.2, 0.3),
                 F_hat_std=(0.01, 0.02, 0.03), held=(1.0, 0.0, math.nan))
    write(**vals2)
    nums, k, flags = StateView(ring).numbers()
    msg = json.loads(state_message(nums, {"mode": "running"}))
    assert msg["type"] == "state" and msg["t"] == 0.5 and k == 500
    assert msg["F_true"] == [None, None, None]  # no TRUTH frame for either row
    assert msg["tau_later"] == [0.1, 0.2, 0.3]
    # issue 22's confidence: the std of each F̂ component and the held joints (null: not said)
    assert msg["F_hat_std"] == [0.01, 0.02, 0.03] and msg["held"] == [1.0, 0.0, None]
    assert msg["currents"] == list(vals["current"]) and msg["F_rendered"] == list(vals["F_rendered"])
    assert "compute_us" not in msg and "flags" not in msg  # the loop's bookkeeping stays inside
    assert np.isfinite(msg["xdot"]).all()


def test_the_truth_of_the_row_before_stands_in_until_the_newest_rows_arrives() -> None:
    from driver.telemetry import FIELDS

    ring = TelemetryRing(64)
    write = row_writer(ring)
    base = {name: (0.0,) * w if w > 1 else 0.0 for name, w in FIELDS}
    write(**dict(base, F_true=(0.0, 0.0, -0.4)))
    write(**dict(base, F_true=(math.nan,) * 3, k=1.0))
    msg = json.loads(state_message(StateView(ring).numbers()[0], {}))
    assert msg["F_true"] == [0.0, 0.0, -0.4]
