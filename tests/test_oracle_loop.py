import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gpc
from gpc.envs import CARTPOLE_ID, ENVS, UnknownEnvironment, UnsupportedEnvironment, make_env, resolve
from gpc.presets import VARIANTS, preset
from gpc.protocols import Action
from gpc.registry import LEARNERS
from teachers import REFERENCES, FeedbackSchedule, OracleTeacher, parse_schedule


def fixed_action(value, k=1):
    nan = np.full(k, np.nan)
    return Action(np.full(k, value, dtype=float), nan, nan, np.full(k, 0.3))


def test_registered_cartpole_passes_the_env_checker():
    env = gym.make(CARTPOLE_ID)
    assert env.spec.max_episode_steps == 200
    check_env(env.unwrapped)


def test_oracle_statistics_match_their_parameters():
    reference = lambda s: np.array([1.0])  # noqa: E731
    teacher = OracleTeacher(reference, [-2.0], [2.0], feedback_rate=0.2, error_rate=0.1, seed=3)
    teacher.reset(7)
    draws = np.array([teacher.advise(np.zeros(1), fixed_action(0.0)).h[0] for _ in range(40_000)])
    given = draws != 0
    assert given.mean() == pytest.approx(0.2, abs=0.01)
    assert (draws[given] == -1).mean() == pytest.approx(0.1, abs=0.01)  # flipped: pointing away from a*


def test_oracle_dead_zone_and_range_fraction():
    reference = lambda s: np.array([0.0, 0.0])  # noqa: E731
    teacher = OracleTeacher(reference, [-2.0, -1.0], [2.0, 1.0], feedback_rate=1.0, seed=0)
    np.testing.assert_allclose(teacher.delta, [0.2, 0.1])  # 5% of each range
    act = Action(np.array([0.19, 0.11]), *(np.full(2, np.nan),) * 2, np.zeros(2))
    np.testing.assert_array_equal(teacher.advise(None, act).h, [0, -1])


def test_active_learning_oracle_uses_the_query_probability():
    teacher = OracleTeacher(lambda s: np.array([1.0]), [-1.0], [1.0], feedback_rate=0.0, seed=1,
                            active_learning=True)
    teacher.reset(0)
    draws = np.array([teacher.advise(None, fixed_action(0.0)).h[0] for _ in range(20_000)])
    assert (draws != 0).mean() == pytest.approx(0.3, abs=0.015)


def test_feedback_schedules():
    assert FeedbackSchedule("exponential", 0.4, tau=0.5).at(2) == pytest.approx(0.4 * np.exp(-1.0))
    assert FeedbackSchedule("linear", 0.4, horizon=10).at(5) == pytest.approx(0.2)
    assert FeedbackSchedule("linear", 0.4, horizon=10).at(20) == 0.0
    assert parse_schedule("exp:0.1", 0.2).tau == 0.1
    with pytest.raises(ValueError, match="expected constant"):
        parse_schedule("sometimes", 0.2)


def test_resolve_and_errors():
    assert resolve("Pendulum-v1").name == "pendulum"
    assert resolve("MountainCarContinuous-v0").gym_id == "MountainCarContinuous-v0"
    with pytest.raises(UnknownEnvironment, match="pendulum, cartpole, lunarlander"):
        resolve("no-such-env")
    with pytest.raises(UnsupportedEnvironment, match="Discrete"):
        make_env("CartPole-v1")


def test_any_box_env_gets_a_default_learner():
    learner = gpc.make_learner("gpc-ns", "MountainCarContinuous-v0")
    assert learner.observation_dim == 2 and learner.config.scaling == "normalized"


def _session(seed, episodes=3, env_name="pendulum", rate=0.2):
    env = gpc.make_env(env_name)
    learner = gpc.make_learner("gpc", env)
    teacher = OracleTeacher.for_env(env_name, env, feedback_rate=rate, error_rate=0.1, seed=seed)
    return env, learner, gpc.teach(env, learner, teacher, episodes, seed=seed)


def test_teach_is_deterministic_bit_for_bit():
    _, _, a = _session(5)
    _, _, b = _session(5)
    _, _, c = _session(6)
    strip = lambda h: [(e.ret, e.steps, tuple(e.corrections), e.dictionary_size, e.mean_rate) for e in h.episodes]  # noqa: E731
    assert strip(a) == strip(b) and strip(a) != strip(c)
    assert len(a.corrections) == len(b.corrections)
    for x, y in zip(a.corrections, b.corrections, strict=True):
        np.testing.assert_array_equal(x.state, y.state)
        np.testing.assert_array_equal(x.rate, y.rate)


def test_short_cartpole_session_clearly_improves_the_policy():
    env = gpc.make_env("cartpole")
    learner = gpc.make_learner("gpc", env)
    before = gpc.evaluate(env, learner, episodes=3).mean()
    teacher = OracleTeacher.for_env("cartpole", env, feedback_rate=0.2, seed=0)
    gpc.teach(env, learner, teacher, 6, seed=0)
    after = gpc.evaluate(env, learner, episodes=3).mean()
    assert before < 60 and after >= 150


def test_observers_see_every_event_and_stop_ends_the_session():
    class Recorder(gpc.Observer):
        def __init__(self):
            self.events = []

        def on_session_start(self, info):
            self.events.append("start")

        def on_episode_start(self, episode, state):
            self.events.append(f"ep{episode}")

        def on_step(self, event):
            self.events.append("step")

        def on_episode_end(self, record):
            self.events.append("end")

        def on_session_end(self, history):
            self.events.append("done")

    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    teacher = OracleTeacher.for_env("pendulum", env, seed=0)
    rec = Recorder()
    calls = iter(range(10_000))
    history = gpc.teach(env, learner, teacher, 5, seed=0, observers=[rec], stop=lambda: next(calls) >= 250)
    assert history.interrupted and len(history.episodes) == 2 and history.episodes[-1].interrupted
    assert rec.events[:2] == ["start", "ep0"] and rec.events[-1] == "done"
    assert rec.events.count("step") == 251


@pytest.mark.parametrize("name", list(ENVS))
def test_every_benchmark_env_has_a_preset_and_a_reference(name):
    spec = ENVS[name]
    env = make_env(spec)
    obs, _ = env.reset(seed=0)
    for learner in LEARNERS:
        for variant in VARIANTS:
            assert preset(name, learner, variant) is not None, (learner, variant)
    action = REFERENCES[name](obs)
    assert env.action_space.contains(action.astype(np.float32))
    view = spec.to_view(obs[None])
    np.testing.assert_allclose(spec.from_view(view)[0], obs, atol=1e-6)


def test_a_step_budget_ends_the_episode_under_way_and_the_session():
    env = make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    teacher = OracleTeacher.for_env("pendulum", env, feedback_rate=0.2, seed=0)
    history = gpc.teach(env, learner, teacher, None, seed=0, total_steps=450)  # Pendulum: 200 steps an episode
    assert [e.steps for e in history.episodes] == [200, 200, 50]
    assert [e.cut_by_budget for e in history.episodes] == [False, False, True]
    assert history.budget_spent and not history.interrupted
    # The same budget with episodes to spare, and a budget the episodes run out before.
    again = gpc.teach(env, gpc.make_learner("gpc", env), OracleTeacher.for_env("pendulum", env, feedback_rate=0.2,
                      seed=0), 10, seed=0, total_steps=450)
    np.testing.assert_array_equal(again.returns, history.returns)
    short = gpc.teach(env, gpc.make_learner("gpc", env), teacher, 1, seed=0, total_steps=450)
    assert [e.steps for e in short.episodes] == [200] and not short.budget_spent
    exact = gpc.teach(env, gpc.make_learner("gpc", env), teacher, None, seed=0, total_steps=400)
    assert [e.cut_by_budget for e in exact.episodes] == [False, False] and exact.budget_spent


@pytest.mark.parametrize("budget", [0, -3, 2.5, True])
def test_a_step_budget_is_a_whole_number_of_at_least_one(budget):
    env = make_env("pendulum")
    teacher = OracleTeacher.for_env("pendulum", env, feedback_rate=0.2, seed=0)
    with pytest.raises(ValueError, match="step budget"):
        gpc.teach(env, gpc.make_learner("gpc", env), teacher, 1, total_steps=budget)
    with pytest.raises(ValueError, match="episodes, a step budget"):
        gpc.teach(env, gpc.make_learner("gpc", env), teacher, None)
