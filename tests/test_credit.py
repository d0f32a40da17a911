"""Credit assignment in GPC: a correction applies to the state acted on ``credit_delay`` steps earlier."""

import contextlib
import json

import numpy as np
import pytest

import gpc
from gpc.check import check_learner
from gpc.registry import load_learner


@pytest.fixture
def env():
    env = gpc.make_env("pendulum")
    yield env
    env.close()


def _states(n, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (n, 3))


def _learner(env, **settings):
    # Table II's small learning rate: a correction's target stays inside the action's bounds, so the tests read
    # the credit rules without the clipping at ±2 (the tuned Pendulum rate alone is 0.93).
    return gpc.make_learner("gpc", env, variant="paper", **settings)


def test_credit_is_off_by_default(env):
    assert _learner(env).config.credit_delay == 0
    plain = _learner(env)
    states = _states(5)
    for s in states:
        a = plain.act(s)
    plain.correct(states[-1], a.action, np.array([1]))
    np.testing.assert_array_equal(plain.policies[0].inputs.reshape(-1, 3)[-1], states[-1])


@pytest.mark.parametrize("how", ["now", "then", "capped"])
def test_a_correction_lands_on_the_state_of_delay_steps_ago_with_the_action_asked_for(env, how):
    learner = _learner(env, credit_delay=3, credit_action=how)
    states = _states(6, 1)
    taken = [learner.act(s).action for s in states]
    judged, then = states[2], taken[2][0]  # three steps before the last
    first = learner.correct(states[-1], taken[-1], np.array([1]))
    np.testing.assert_array_equal(learner.policies[0].inputs.reshape(-1, 3)[-1], judged)
    assert first.target[0] == pytest.approx(then + first.rate[0])  # the policy has not moved yet: all agree
    now = float(learner.predict_policy(judged)[0][0, 0])
    assert now > then  # the first correction moved the policy at the judged state
    second = learner.correct(states[-1], taken[-1], np.array([1]))  # a second press, on the same step
    r = second.rate[0]
    expected = {"then": then + r, "now": now + r, "capped": max(min(now + r, then + r), now)}[how]
    assert second.target[0] == pytest.approx(min(expected, 2.0))


def test_a_new_episode_forgets_the_trace(env):
    learner = _learner(env, credit_delay=5, credit_action="then")
    for s in _states(10, 3):
        learner.act(s)
    learner.new_episode()
    fresh = _states(2, 4)
    learner.act(fresh[0])
    learner.act(fresh[1])
    learner.correct(fresh[1], learner.act(fresh[1]).action, np.array([-1]))
    np.testing.assert_array_equal(learner.policies[0].inputs.reshape(-1, 3)[-1], fresh[0])  # the oldest stands in


def test_the_same_calls_build_the_same_learner_and_the_settings_save(env, tmp_path):
    calls = []
    rng = np.random.default_rng(5)
    for s in _states(60, 5):
        calls.append(("act", s))
        if rng.random() < 0.3:
            calls.append(("correct", s, rng.choice([-1, 1])))
    replicas = []
    for _ in range(2):
        learner = _learner(env, credit_delay=4)
        last = None
        for call in calls:
            if call[0] == "act":
                last = learner.act(call[1]).action
            else:
                learner.correct(call[1], last, np.array([call[2]]))
        replicas.append(learner)
    probe = _states(20, 6)
    np.testing.assert_array_equal(replicas[0].predict_policy(probe)[0], replicas[1].predict_policy(probe)[0])
    loaded = load_learner(replicas[0].save(tmp_path / "p.npz"))
    assert (loaded.config.credit_delay, loaded.config.credit_action) == (4, "soft")
    np.testing.assert_array_equal(loaded.predict_policy(probe)[0], replicas[0].predict_policy(probe)[0])


@pytest.mark.parametrize("how", ["now", "then", "capped"])
def test_a_credit_assigned_learner_keeps_the_contract(env, how):
    check_learner(_learner(env, credit_delay=3, credit_action=how), env, steps=20)


def test_the_settings_refuse_bad_values(env):
    with pytest.raises(ValueError, match="credit_action"):
        _learner(env, credit_delay=2, credit_action="later")
    with pytest.raises(ValueError, match="credit_delay"):
        _learner(env, credit_delay=-1)


def test_credit_repairs_a_delayed_teacher_on_pendulum():
    from gpc.loop import evaluate, teach
    from teachers import Delay, ModelledTeacher, OracleTeacher

    results = {}
    for credit in (0, 6):
        env = gpc.make_env("pendulum")
        learner = gpc.make_learner("gpc", env, credit_delay=credit)
        teacher = ModelledTeacher(OracleTeacher.for_env("pendulum", env, feedback_rate=0.2, seed=0), [Delay(0.2)],
                                  fps=30, seed=0)
        teach(env, learner, teacher, 10, seed=0)
        results[credit] = evaluate(env, learner, 3, seed=1_000).mean()
        env.close()
    assert results[6] > results[0] + 200


def test_the_cli_builds_a_delayed_teacher_and_a_credit_assigned_learner(env):
    from gpc.app.cli import build_parser
    from gpc.app.common import CLIError
    from gpc.app.teach import TeachOptions, session_learner, session_teacher
    from gpc.envs import resolve
    from teachers import ModelledTeacher

    parser = build_parser()
    spec = resolve("pendulum")

    def options(*argv):
        return TeachOptions.from_args(parser.parse_args(["teach", "pendulum", *argv]))

    args = options("--teacher-model", "delay=0.2,lapse=0.1", "--credit", "on")
    learner, teacher = session_learner(args, env, spec), session_teacher(args, env, spec)
    # estimated, with 0.3 s (9 steps at 30 per second) assumed until then: not the model's 0.2 s
    assert learner.config.credit_auto and learner.config.credit_delay == 9
    assert isinstance(teacher, ModelledTeacher) and len(teacher.models) == 2
    told = options("--teacher-model", "delay=0.2", "--credit-delay", "0.2")
    assert session_learner(told, env, spec).config.credit_delay == 6  # 0.2 s at the env's 30 frames per second
    plain = options()
    assert session_learner(plain, env, spec).config.credit_delay == 0
    assert not isinstance(session_teacher(plain, env, spec), ModelledTeacher)
    fps = options("--credit-delay", "0.5", "--fps", "10")
    assert session_learner(fps, env, spec).config.credit_delay == 5
    coach = options("--learner", "coach", "--credit", "on")
    assert session_learner(coach, env, spec).config.credit_delay == 9  # the person default 0.3 s
    with pytest.raises(CLIError, match="--teacher-model"):
        options("--teacher", "keyboard", "--teacher-model", "lapse=0.1")


def test_soft_credit_shrinks_the_step_by_how_far_the_policy_has_moved_already(env):
    learner = _learner(env, credit_delay=3, credit_action="soft")
    states = _states(6, 1)
    taken = [learner.act(s).action for s in states]
    judged, then = states[2], taken[2][0]
    first = learner.correct(states[-1], taken[-1], np.array([1]))
    assert first.target[0] == pytest.approx(then + first.rate[0])  # nothing moved yet: the full step
    assert first.credit_delay == 3
    now = float(learner.predict_policy(judged)[0][0, 0])
    second = learner.correct(states[-1], taken[-1], np.array([1]))  # the same stale judgment again
    r = second.rate[0]
    assert second.target[0] == pytest.approx(now + r * r / (r + (now - then)))
    assert now < second.target[0] < now + r


def _arrivals(estimator, firsts, length=60):
    """Feed episodes whose first correction arrives at the given steps (-1: none), with later ones after it."""
    for first in firsts:
        estimator.new_episode()
        for t in range(length):
            estimator.step()
            if first >= 0 and t >= first and (t - first) % 4 == 0:
                estimator.correction()
    estimator.new_episode()


def test_the_delay_estimate_is_the_first_corrections_lower_edge_for_a_fixed_delay():
    from gpc.credit import DelayEstimator

    estimator = DelayEstimator(40)
    assert estimator.estimate() is None
    rng = np.random.default_rng(0)
    waits = rng.geometric(0.3, size=12) - 1  # the decision comes a few steps into the episode
    _arrivals(estimator, (15 + waits).tolist() + [-1, -1])
    found = estimator.estimate()
    assert found.steps == 15 and found.spread == 0 and found.episodes == 12
    again = DelayEstimator.from_state(estimator.state())
    assert again.estimate() == found


def test_the_delay_estimate_leaves_out_keys_pressed_before_the_episode_was_seen():
    from gpc.credit import DelayEstimator

    estimator = DelayEstimator(30)
    _arrivals(estimator, [0, 0, 0, 10, 11, 10, 12])  # three keys held down as the episode began
    assert estimator.estimate().steps == 10 and estimator.episodes == 4


def test_a_learner_finds_the_delay_itself_and_credits_there(env):
    """Until the estimate rests on credit_auto_episodes episodes the assumed credit_delay holds, then the estimate."""
    learner = _learner(env, credit_auto=True, credit_max_delay=20, credit_delay=4, credit_auto_episodes=2,
                       credit_lead=1, credit_action="then")
    assert learner.delay_estimate is None and learner.remembers_acts
    states = _states(30, 7)
    for episode in range(4):
        learner.new_episode()
        for t, s in enumerate(states):
            a = learner.act(s).action
            if t in (8, 12 + episode):  # each episode's first correction 8 steps in, and a later one
                update = learner.correct(s, a, np.array([1]))
                back = 4 + 1 if learner.delay_estimate.episodes < 2 else learner.delay_estimate.steps + 1
                assert update.credit_delay == back == (5 if episode == 0 else 9)
                entry = learner.policies[0].inputs.reshape(-1, 3)[update.index[0]]
                np.testing.assert_array_equal(entry, states[max(0, t - int(back))])
    assert learner.delay_estimate.steps == 8 and learner.delay_estimate.episodes == 4
    plain = _learner(env)
    plain.act(states[0])
    assert np.isnan(plain.correct(states[0], plain.act(states[0]).action, np.array([1])).credit_delay)


@pytest.mark.parametrize("seconds", [0.2, 0.4, 0.6])
def test_the_learner_finds_a_fixed_delay_within_two_steps_after_thirty_corrections(seconds):
    """On Lunar Lander (γ 0.2, 50 steps/s); benchmarks/delay_estimate.py measures every task and spread delays."""
    from gpc.loop import Observer, teach
    from teachers import Delay, ModelledTeacher, OracleTeacher

    env = gpc.make_env("lunarlander")
    learner = gpc.make_learner("gpc", env, credit_auto=True, credit_max_delay=75, credit_auto_episodes=1)
    found = []

    class Thirty(Observer):
        def on_step(self, event):
            if event.update is not None and learner.corrections == 30:
                found.append(learner.delay_estimate.steps)
                stop.append(True)

    stop = []
    teacher = ModelledTeacher(OracleTeacher.for_env("lunarlander", env, feedback_rate=0.2, seed=3),
                              [Delay(seconds)], fps=50, seed=3)
    teach(env, learner, teacher, 10, seed=3, observers=[Thirty()], stop=lambda: bool(stop))
    env.close()
    assert found and abs(found[0] - 50 * seconds) <= 2


def test_the_cli_teaches_on_a_budget_of_steps_with_the_delay_found_by_the_learner(capsys, tmp_path):
    """The estimate is in the JSON, and over the session in the recording: the dashboard's credit delay plot
    and `gpc inspect`'s credit line (steps back, and seconds at the session's clock)."""
    from gpc.app.cli import main
    from viz.inspect import read_blueprint, read_session, summarize

    path = tmp_path / "c.rrd"
    code = main(["teach", "lunarlander", "--feedback-rate", "0.2", "--teacher-model", "delay=0.3",
                 "--credit-delay", "auto", "--total-steps", "700", "--save", str(path), "--viewer", "none",
                 "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["steps"] == 700 and out["budget_spent"] and out["credit"] == "auto"
    estimate = out["credit_delay_estimate"]
    assert abs(estimate["steps"] - 15) <= 2 and estimate["seconds"] == pytest.approx(estimate["steps"] / 50)
    summary = summarize(path)
    credit = summary["credit_delay"]
    corrected = read_session(path).split()[1]
    assert len(credit) == int(corrected.sum()) > 0  # one per corrected step (out["corrections"] counts dimensions)
    assert [step for step, _ in credit] == sorted(step for step, _ in credit)
    lead = summary["session"]["settings"]["credit_lead"]
    assert credit[-1][1] == round(estimate["steps"]) + lead  # the last correction went as far back as estimated
    titles = {fields.get("ViewBlueprint:display_name") for fields in read_blueprint(path).values()}
    assert "credit delay" in titles
    assert main(["inspect", str(path)]) == 0
    line = " ".join(capsys.readouterr().out.split())
    assert f"credit steps back (found by the learner): {credit[0][1]:g} (" in line
    assert f"at correction {len(credit)}; seconds: without the lead of {lead} steps, at 50 steps/s" in line


@pytest.mark.parametrize("argv, says", [
    (["--total-steps", "0"], "--total-steps is a budget of steps and must be at least 1, got 0"),
    (["--total-steps", "-3"], "--total-steps: expected a whole number"),
    (["--total-steps", "2.5"], "--total-steps: expected a whole number"),
    (["--credit-delay", "-1"], "--credit-delay: expected a number of seconds"),
    (["--credit-delay", "soon"], "--credit-delay: expected a number of seconds"),
    (["--credit-delay", "auto", "--credit", "off"], "which --credit off turns off"),
    (["--credit-delay", "auto", "--learner", "coach"], "cannot estimate the teacher's delay"),
])
def test_bad_budgets_and_credit_delays_are_one_line_and_exit_2(capsys, argv, says):
    from gpc.app.cli import main

    with pytest.raises(SystemExit) if argv[1] in ("-3", "2.5", "-1", "soon") else contextlib.nullcontext():
        code = main(["teach", "pendulum", "--no-record", *argv])
        assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]
