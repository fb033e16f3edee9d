"""Scenario files take a scene (the daemon's vocabulary); the built-in S7 renders a wall."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.scenario import ScenarioError, paper_scenarios, parse_scenarios
from estimator.scenes import Wall
from firmware_sim.offline import run_scenario

BASE = """
[[scenario]]
id = "w"
duration = 0.5
force.z = [{ type = "step", amplitude = -1.0, time = 0.05 }]
"""


def test_a_wall_scene_is_parsed_into_the_estimators_wall():
    (scn,) = parse_scenarios(BASE + 'scene = { type = "wall", point = [0, 0, 0.105], normal = [0, 0, 2] }\n')
    assert scn.controlled and scn.scene["type"] == "wall"
    wall = scn.make_scene()
    assert isinstance(wall, Wall) and wall.normal == (0.0, 0.0, 1.0) and wall.point == (0.0, 0.0, 0.105)
    (free,) = parse_scenarios(BASE + 'scene = { type = "none" }\n')
    assert not free.controlled and free.make_scene() is None


@pytest.mark.parametrize("scene,match", [
    ('{ type = "cube" }', r"scene.type': expected one of 'none', 'wall', 'sphere', 'viscous'"),
    ('{ type = "wall", point = [0, 0, 0.1] }',
     r"scene.normal' is missing: a wall scene needs point and normal"),
    ('{ type = "sphere", center = [0, 0, 0.1], radius = -1.0 }', r"scene.radius': expected a number > 0"),
    ('{ type = "viscous", b = 1.0, radius = 2.0 }', r"scene.radius' does not apply to scene type 'viscous'"),
    ('"wall"', r"scene': expected a table"),
])
def test_each_bad_scene_is_named(scene, match):
    with pytest.raises(ScenarioError, match=match):
        parse_scenarios(BASE + f"scene = {scene}\n")


def test_a_scenario_has_a_desired_force_or_a_scene_not_both():
    with pytest.raises(ScenarioError, match="not both"):
        parse_scenarios(BASE + 'desired.z = [{ type = "sine", amplitude = 0.1, frequency = 1.0 }]\n'
                        'scene = { type = "viscous", b = 1.0 }\n')


def test_s7_the_wall_holds_the_hand_that_leans_on_it():
    """With the true force (the force-sensor baseline) the rendered wall holds the handle the hand
    pushes 1.5 N down (it sinks in while it slides along the wall: a passive device brakes its
    motion, it cannot push back); without the wall the same hand drives the handle far below it
    (and out of the workspace a few seconds on)."""
    s7 = paper_scenarios()[7]
    assert s7.scene["type"] == "wall" and s7.duration == 6.0
    rendered = run_scenario(s7, "jkf", user_force="sensor")  # the whole 6 s: it stays inside
    free = run_scenario(s7.with_(scene=None, duration=1.9), "jkf")  # (it leaves the workspace later)
    assert rendered.controlled and not free.controlled
    first = slice(0, 1900)
    assert rendered.x[first, 2].min() > free.x[:, 2].min() + 0.02
    push = slice(2000, 4000)  # 2.0–4.0 s: leaning on the wall
    assert rendered.x[push, 2].min() > 0.080
    # the brakes push back: the displayed force's z component, in contact, is upward
    contact = rendered.x[push, 2] <= 0.1005
    assert contact.mean() > 0.5 and np.median(rendered.F_disp[push][contact, 2]) > 0.5
