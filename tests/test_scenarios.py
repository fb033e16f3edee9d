import math

import pytest

from estimator.scenario import ScenarioError, paper_scenarios, parse_scenarios
from estimator.waveforms import Multisine, RampIn, Sine, Square, Step

GOOD = """
[[scenario]]
id = "custom"
duration = 0.5
start = [0.0, 0.01, 0.115]
force.x = [{ type = "sine", amplitude = 1.0, frequency = 2.0 },
           { type = "multisine", amplitudes = [0.2, 0.1], frequencies = [3.0, 7.0] }]
force.z = [{ type = "step", amplitude = 0.5, time = 0.1 },
           { type = "ramp-in", amplitude = 0.2, duration = 0.2 }]
hand = { stiffness = 100.0, damping = 1.0 }
observer = { momentum_gain = 800.0 }
"""


def test_user_file_parses_every_waveform_type():
    (s,) = parse_scenarios(GOOD)
    assert s.id == "custom" and s.duration == 0.5 and s.start == (0.0, 0.01, 0.115)
    fx = 1.0 * math.sin(2 * math.pi * 2 * 0.05) + 0.2 * math.sin(2 * math.pi * 3 * 0.05) \
        + 0.1 * math.sin(2 * math.pi * 7 * 0.05)
    assert s.force(0.05)[0] == pytest.approx(fx)
    assert s.force(0.05)[2] == pytest.approx(0.2 * 0.05 / 0.2)  # ramp only, step not yet
    assert s.force(0.15)[2] == pytest.approx(0.5 + 0.2 * 0.15 / 0.2)
    assert s.observer.momentum_gain == 800.0 and s.hand.stiffness == 100.0
    assert s.force.edges(s.duration) == [0.1]


@pytest.mark.parametrize(
    "text, key",
    [
        (GOOD.replace("duration = 0.5", "duration = -1"), "duration"),
        (GOOD.replace("stiffness", "stifness"), "hand.stifness"),
        (GOOD.replace('type = "sine"', 'type = "sinus"'), "force.x[0].type"),
        (GOOD.replace("frequency = 2.0", "frequency = 'fast'"), "force.x[0].frequency"),
        (GOOD.replace("start = [0.0, 0.01, 0.115]", "start = [0.0, 0.01]"), "start"),
        (GOOD.replace("momentum_gain", "kalman_gain"), "observer.kalman_gain"),
        (GOOD.replace('id = "custom"', 'id = "custom"\ncolour = 3'), "colour"),
        (GOOD.replace("amplitude = 0.5, time", "time"), "amplitude"),
        ("[[scenario]]\nid = 1\nforce = {}\n", "duration"),
        ("this is = not toml [", "TOML"),
    ],
)
def test_bad_key_or_value_names_the_key(text, key):
    with pytest.raises(ScenarioError, match=key.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        parse_scenarios(text)


def test_paper_scenarios_are_builtin_entries_of_the_same_format():
    S = paper_scenarios()
    assert {1, 2} <= set(S)
    assert S[1].force(0.1) == (0.0, 0.0, 0.4) and S[1].force(0.6) == (0.0, 0.0, -0.4)
    assert S[2].hand.stiffness > 0  # S2 needs the hand impedance to stay inside
    assert S[1].paper.mean_direction_error_deg == 1.46


def test_waveforms_against_closed_forms():
    sq = Square(2.0, 1.0)
    assert [sq(t) for t in (0.0, 0.25, 0.5, 0.75, 1.0)] == [2.0, 2.0, -2.0, -2.0, 2.0]
    assert sq.edges(2.0) == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert Sine(1.0, 1.0, phase=math.pi / 2)(0.0) == pytest.approx(1.0)
    assert Step(3.0, 0.2)(0.2) == 3.0 and Step(3.0, 0.2)(0.19) == 0.0
    assert RampIn(1.0, 0.5)(0.25) == pytest.approx(0.5) and RampIn(1.0, 0.5)(2.0) == 1.0
    with pytest.raises(ValueError):
        Multisine((1.0,), (1.0, 2.0))


def test_compiled_profile_equals_the_waveform_objects():
    import random

    from estimator.waveforms import Axis, Profile3

    rnd = random.Random(3)
    kinds = [lambda: Sine(rnd.uniform(-2, 2), rnd.uniform(0.1, 5), rnd.uniform(0, 6), rnd.uniform(-1, 1)),
             lambda: Square(rnd.uniform(-2, 2), rnd.uniform(0.1, 5), rnd.uniform(0, 6), rnd.uniform(-1, 1)),
             lambda: Multisine((rnd.uniform(0, 1), rnd.uniform(0, 1)), (1.0, rnd.uniform(2, 9))),
             lambda: Step(rnd.uniform(-1, 1), rnd.uniform(0, 1)),
             lambda: RampIn(rnd.uniform(-1, 1), rnd.uniform(0.1, 1), rnd.uniform(0, 0.5))]
    for _ in range(30):
        axes = [Axis(tuple(rnd.choice(kinds)() for _ in range(rnd.randint(0, 3)))) for _ in range(3)]
        prof = Profile3(*axes)
        for t in [rnd.uniform(0, 2) for _ in range(20)] + [0.0, 0.5, 1.0]:
            assert prof(t) == pytest.approx(tuple(sum(w(t) for w in ax.terms) for ax in axes), abs=1e-12)
