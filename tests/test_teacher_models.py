"""Teacher models (``teachers.models``): each one's statistics, seeding, and the CLI's ``--teacher-model``."""

import argparse
import math

import numpy as np
import pytest

from gpc.app.options import TeacherOptions
from gpc.app.registry import credit_overrides, session_clock
from gpc.protocols import Action
from teachers import (
    Bias,
    Delay,
    Fatigue,
    Lapse,
    ModelledTeacher,
    OneDimension,
    OracleTeacher,
    Repeat,
    Threshold,
)
from teachers.models import psychometric_wrong_sign
from teachers.spec import parse_teacher_model

NAN = np.array([np.nan])


def _oracle(rate=1.0, error=0.0, delta=0.05, k=1):
    """An oracle on [-1, 1]^k whose reference is the state itself."""
    return OracleTeacher(lambda s: np.asarray(s, dtype=float)[:k], -np.ones(k), np.ones(k), feedback_rate=rate,
                         error_rate=error, delta=delta, seed=0)


def _action(a):
    a = np.atleast_1d(np.asarray(a, dtype=float))
    nan = np.full(a.size, np.nan)
    return Action(a, nan, nan, nan)


def _run(teacher, states, actions):
    return np.array([teacher.advise(np.atleast_1d(s), _action(a)).h for s, a in zip(states, actions, strict=True)])


def test_a_fixed_delay_shifts_the_feedback_by_its_steps():
    teacher = ModelledTeacher(_oracle(), [Delay(0.2)], fps=30, seed=0)  # 6 steps
    teacher.reset(1)
    rng = np.random.default_rng(0)
    states = rng.choice([-0.5, 0.5], size=100)
    h = _run(teacher, states, np.zeros(100))[:, 0]
    assert np.all(h[:6] == 0)
    np.testing.assert_array_equal(h[6:], np.sign(states[:-6]))
    assert set(teacher.delays) == {6}


def test_a_drawn_delay_has_the_mean_and_spread_asked_for():
    teacher = ModelledTeacher(_oracle(), [Delay(0.4, sd=0.15)], fps=50, seed=0)
    teacher.reset(3)
    _run(teacher, np.full(4000, 0.5), np.zeros(4000))
    d = np.array(teacher.delays)
    assert d.size == 4000
    assert abs(d.mean() - 20.0) < 0.5  # 0.4 s at 50 steps/s
    assert abs(d.std() - 7.5) < 0.5  # 0.15 s
    assert d.min() >= 0


def test_a_reset_drops_pending_feedback():
    teacher = ModelledTeacher(_oracle(), [Delay(0.5)], fps=10, seed=0)
    teacher.reset(0)
    _run(teacher, np.full(3, 0.5), np.zeros(3))
    teacher.reset(1)
    assert not _run(teacher, np.zeros(5), np.zeros(5)).any()  # nothing from the last episode arrives


def test_lapses_skip_corrections_with_their_probability():
    teacher = ModelledTeacher(_oracle(rate=0.5), [Lapse(0.3)], seed=0)
    teacher.reset(2)
    h = _run(teacher, np.full(20000, 0.5), np.zeros(20000))
    assert abs(np.mean(h != 0) - 0.5 * 0.7) < 0.015


def test_fatigue_halves_the_rate_every_half_life():
    assert Fatigue(100).factor(100) == pytest.approx(0.5)
    teacher = ModelledTeacher(_oracle(rate=1.0), [Fatigue(50)], seed=0)
    teacher.reset(4)
    T = 2000
    _run(teacher, np.full(T, 0.5), np.zeros(T))
    # dn/dt = 2^(−n/H) gives n(T) = H·log2(1 + T·ln2/H).
    expected = 50 * math.log2(1 + T * math.log(2) / 50)
    assert abs(teacher.given - expected) < 0.1 * expected


@pytest.mark.parametrize("error", [0.02, 0.1, 0.3])
def test_the_threshold_is_a_psychometric_function_of_the_error(error):
    sigma, delta = 0.05, 0.05  # fractions of the range 2
    teacher = ModelledTeacher(_oracle(delta=delta), [Threshold(sigma)], seed=0)
    teacher.reset(5)
    n = 20000
    h = _run(teacher, np.full(n, error), np.zeros(n))[:, 0]
    corrects, wrong = psychometric_wrong_sign(error, sigma * 2.0, delta * 2.0)
    assert abs(np.mean(h != 0) - corrects) < 0.015
    given = h[h != 0]
    assert abs(np.mean(given < 0) - wrong) < 0.02


def test_the_wrong_sign_grows_as_the_error_shrinks():
    chances = [psychometric_wrong_sign(e, 0.1, 0.1)[1] for e in (0.0, 0.05, 0.1, 0.3)]
    assert chances[0] == pytest.approx(0.5)
    assert all(a > b for a, b in zip(chances, chances[1:], strict=False))


def test_a_bias_shifts_the_reference():
    teacher = ModelledTeacher(_oracle(delta=0.05), [Bias(0.1)], seed=0)  # 0.1·range 2 = 0.2 beyond δ = 0.1
    teacher.reset(0)
    h = _run(teacher, np.zeros(200), np.zeros(200))[:, 0]  # the action is the reference: the oracle says nothing
    assert np.all(h == 1)
    assert not _run(ModelledTeacher(_oracle(), [], seed=0), np.zeros(50), np.zeros(50)).any()


def test_one_dimension_at_a_time_keeps_the_most_wrong_one():
    teacher = ModelledTeacher(_oracle(k=2), [OneDimension()], seed=0)
    teacher.reset(0)
    h = _run(teacher, [np.array([0.3, -0.8])] * 50, [np.zeros(2)] * 50)
    np.testing.assert_array_equal(h, np.tile([0, -1], (50, 1)))


def test_large_errors_are_pressed_again():
    teacher = ModelledTeacher(_oracle(rate=1.0), [Repeat(0.25, presses=3)], seed=0)
    teacher.reset(0)
    # One large error (0.8 on the range 2: 0.4 of it, beyond 0.25), then silence.
    h = _run(teacher, [0.8, 0, 0, 0, 0], np.zeros(5))[:, 0]
    np.testing.assert_array_equal(h, [1, 1, 1, 0, 0])
    small = ModelledTeacher(_oracle(rate=1.0), [Repeat(0.25, presses=3)], seed=0)
    small.reset(0)
    np.testing.assert_array_equal(_run(small, [0.2, 0, 0], np.zeros(3))[:, 0], [1, 0, 0])


def test_every_draw_is_reproducible_and_the_stream_does_not_depend_on_the_learner():
    models = [Delay(0.3, sd=0.1), Lapse(0.2), Fatigue(100), Threshold(0.05), Bias(0.02), Repeat(0.2)]
    rng = np.random.default_rng(1)
    states, actions = rng.uniform(-1, 1, 300), rng.uniform(-1, 1, 300)
    runs = []
    for _ in range(2):
        teacher = ModelledTeacher(_oracle(rate=0.5, error=0.1), models, fps=50, seed=0)
        teacher.reset(7)
        runs.append(_run(teacher, states, actions))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = ModelledTeacher(_oracle(rate=0.5, error=0.1), models, fps=50, seed=0)
    other.reset(8)
    assert not np.array_equal(runs[0], _run(other, states, actions))


def test_models_refuse_bad_values_and_duplicates():
    with pytest.raises(ValueError, match="lapse"):
        Lapse(1.5)
    with pytest.raises(ValueError, match="delay"):
        Delay(-0.1)
    with pytest.raises(ValueError, match="at most one Delay"):
        ModelledTeacher(_oracle(), [Delay(0.1), Delay(0.2)])


def test_the_cli_spec_reads_every_key_and_names_what_is_wrong():
    models = parse_teacher_model("delay=0.3,jitter=0.1,lapse=0.1,fatigue=200,threshold=0.05,bias=-0.02,onedim=1,"
                                 "repeat=0.3,presses=3")
    kinds = {type(m): m for m in models}
    assert kinds[Delay] == Delay(0.3, 0.1) and kinds[Repeat] == Repeat(0.3, 3) and OneDimension in kinds
    assert len(parse_teacher_model("human")) == 6
    for bad, message in (("delay", "KEY=VALUE"), ("speed=1", "unknown key"), ("lapse=x", "must be a number"),
                         ("jitter=0.1", "give delay"), ("lapse=2", "lapse probability"), ("delay=1,delay=2", "twice")):
        with pytest.raises(ValueError, match=message):
            parse_teacher_model(bad)


def test_the_cli_options_parse_and_set_the_credit_delay_in_steps():
    from gpc.agent import GPCConfig
    from gpc.coach import CoachConfig

    parser = argparse.ArgumentParser()
    parser.add_argument("--fps", type=float, default=None)
    TeacherOptions.add_to(parser)

    class Env:
        metadata = {"render_fps": 50}

    def overrides(args, config):  # an env without a task of ours: a person's pace is its frame rate
        teacher = TeacherOptions.from_args(args)
        return credit_overrides(teacher, config, session_clock(teacher.teacher, args.fps, "", Env()))

    args = parser.parse_args(["--teacher-model", "delay=0.3", "--credit", "on"])
    auto = {"credit_auto": True, "credit_max_delay": 75, "credit_delay": 15}  # up to 1.5 s; 0.3 s until it knows
    assert overrides(args, GPCConfig) == auto  # the model's delay is not told
    assert overrides(args, CoachConfig) == {"credit_delay": 15, "credit_assignment": 1}  # 0.3 s, assumed
    assert overrides(parser.parse_args([]), GPCConfig) == {}  # the oracle: off
    assert overrides(parser.parse_args(["--teacher", "keyboard"]), GPCConfig) == auto
    assert overrides(parser.parse_args(["--credit-delay", "0.3"]), GPCConfig) == {"credit_delay": 15}
    args = parser.parse_args(["--credit-delay", "0.2", "--fps", "20"])
    assert overrides(args, CoachConfig) == {"credit_delay": 4, "credit_assignment": 1}
    with pytest.raises(SystemExit):
        parser.parse_args(["--teacher-model", "nonsense=1"])


def test_an_anticipating_teacher_judges_where_the_state_is_heading():
    from teachers import Anticipate

    teacher = ModelledTeacher(_oracle(), [Anticipate(0.1)], fps=30, seed=0)  # 3 steps ahead
    teacher.reset(0)
    # The state (the reference) climbs by 0.1 a step: at 0.2 with the action at 0.2, the teacher sees 0.5 coming.
    h = _run(teacher, [0.0, 0.1, 0.2], [0.0, 0.1, 0.2])[:, 0]
    assert h.tolist() == [0, 1, 1]
    plain = ModelledTeacher(_oracle(), [], fps=30, seed=0)
    plain.reset(0)
    assert _run(plain, [0.0, 0.1, 0.2], [0.0, 0.1, 0.2])[:, 0].tolist() == [0, 0, 0]


def test_a_held_key_corrects_at_its_rate_until_the_error_is_gone_as_late_as_it_was_pressed():
    from teachers import Hold

    teacher = ModelledTeacher(_oracle(), [Hold(10.0), Delay(0.1)], fps=50, seed=0)  # every 5 steps, 5 steps late
    teacher.reset(0)
    actions = np.r_[np.zeros(20), np.full(20, 0.5)]  # wrong for 20 steps, then right
    h = _run(teacher, np.full(40, 0.5), actions)[:, 0]
    assert np.flatnonzero(h).tolist() == [5, 10, 15, 20]  # pressed at 0, repeats every 5, arrives 5 late
    assert teacher.given == 1 and teacher.delays == [5]
    models = parse_teacher_model("delay=0.3,hold=8,anticipate=0.25")
    assert {type(m).__name__ for m in models} == {"Delay", "Hold", "Anticipate"}
    with pytest.raises(ValueError, match="held key"):
        parse_teacher_model("hold=0")
