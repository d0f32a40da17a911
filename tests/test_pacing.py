"""The paced loop: what a person sees is each action reaching the environment on its deadline.

The loop's clock is replaced by a simulated one that only the learner's work advances, so these tests are exact
and take no wall time.
"""

import types

import numpy as np
import pytest

import gpc
import gpc.loop
from gpc.protocols import Action, Feedback, SessionControl, Update


class Clock:
    def __init__(self):
        self.now = 100.0
        self.sleeps = []

    def perf_counter(self):
        return self.now

    def sleep(self, seconds):
        self.sleeps.append(seconds)
        self.now += seconds


class SlowLearner:
    """A learner whose act and correct take a known time on the simulated clock, and that logs what it is asked."""

    name, env_id, has_gp_maps, remembers_acts, config = "slow", "", False, False, None

    def __init__(self, clock, log, act_cost, correct_cost):
        self.clock, self.log = clock, log
        self.act_cost, self.correct_cost = act_cost, correct_cost
        self.observation_dim = 3
        self.action_low, self.action_high = np.array([-2.0]), np.array([2.0])
        self.corrections = 0

    def act(self, state):
        self.log.append("act")
        self.clock.now += self.act_cost
        nan = np.full(1, np.nan)
        return Action(np.array([0.5]), nan, nan, nan)

    def correct(self, state, action, h):
        self.log.append("correct")
        self.clock.now += self.correct_cost
        self.corrections += 1
        return Update(np.ones(1), np.zeros(1, dtype=bool), np.zeros(1, dtype=int), np.array([0.6]))

    def new_episode(self):
        pass

    def dictionary_size(self):
        return self.corrections

    def learning_rate_range(self):
        return 1.0, 1.0


class EveryOther:
    """Corrects every ``every``-th step."""

    def __init__(self, log, every=2):
        self.log, self.every, self.calls = log, every, 0
        self.control = SessionControl()

    def reset(self, seed=None):
        pass

    def advise(self, state, action):
        self.log.append("advise")
        self.calls += 1
        return Feedback(np.array([1 if self.calls % self.every == 0 else 0]))


class LoggedEnv:
    def __init__(self, env, log):
        self.env, self.log = env, log
        self.action_space = env.action_space

    def reset(self, **kwargs):
        return self.env.reset(**kwargs)

    def step(self, action):
        self.log.append("step")
        return self.env.step(action)


@pytest.fixture
def clock(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(gpc.loop, "time", types.SimpleNamespace(perf_counter=clock.perf_counter, sleep=clock.sleep))
    return clock


class Waits(gpc.Observer):
    def __init__(self, log, clock):
        self.log, self.clock, self.at = log, clock, []

    def on_wait(self):
        self.log.append("wait")
        self.at.append(self.clock.now)


def session(clock, act_cost, correct_cost, fps=10.0, steps=8, every=2):
    log = []
    env = LoggedEnv(gpc.make_env("pendulum"), log)
    learner = SlowLearner(clock, log, act_cost, correct_cost)
    waits = Waits(log, clock)
    history = gpc.teach(env, learner, EveryOther(log, every), 1, seed=0, max_steps=steps, fps=fps, observers=[waits])
    return history, log


def test_the_correction_follows_the_step_and_precedes_the_next_action(clock):
    """And observers hear when the loop, its next action chosen, waits for the deadline."""
    _, log = session(clock, 0.01, 0.02, steps=4)
    assert log == ["act", "wait", "advise", "step", "act", "wait", "advise", "step", "correct",
                   "act", "wait", "advise", "step", "act", "wait", "advise", "step", "correct"]
    _, log = session(clock, 0.01, 0.02, steps=4, fps=None)
    assert "wait" not in log


def test_work_that_fits_in_the_period_makes_no_action_late(clock):
    """At 10 steps/s, acting (30 ms) and correcting (60 ms) fit in the 100 ms a state is held for."""
    history, _ = session(clock, act_cost=0.03, correct_cost=0.06)
    np.testing.assert_allclose(history.action_lateness, 0.0, atol=1e-9)
    np.testing.assert_allclose(history.step_intervals, 0.1, atol=1e-9)  # every step exactly one period apart
    assert len(history.action_lateness) == 8 and len(history.step_intervals) == 7
    assert history.action_lateness_ms == pytest.approx({"p50": 0.0, "p99": 0.0, "max": 0.0}, abs=1e-6)
    assert history.episodes[0].late_steps == 0


def test_work_that_overruns_the_period_delays_the_next_action_only(clock):
    """A correction of 90 ms after an act of 30 ms overruns a 100 ms period by 20 ms: the next action is 20 ms
    late, and the uncorrected step after it catches up."""
    history, _ = session(clock, act_cost=0.03, correct_cost=0.09)
    late_ms = np.asarray(history.action_lateness) * 1e3
    # steps 2, 4, 6 and 8 are corrected: the action after each is 20 ms late (the first step is not)
    np.testing.assert_allclose(late_ms, [0, 0, 20, 0, 20, 0, 20, 0], atol=1e-6)
    assert history.action_lateness_ms["max"] == pytest.approx(20.0)
    assert history.episodes[0].late_steps == 0


def test_a_loop_more_than_a_period_behind_drops_the_lag(clock):
    """Corrections of 250 ms at 10 steps/s: the action after one is more than a period late, and the next is
    due one period after it (the loop does not rush to catch up)."""
    history, _ = session(clock, act_cost=0.01, correct_cost=0.25, steps=4)
    late_ms = np.asarray(history.action_lateness) * 1e3
    np.testing.assert_allclose(late_ms, [0, 0, 160, 0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(history.step_intervals) * 1e3, [100, 260, 100], atol=1e-6)
    assert history.episodes[0].late_steps == 1


def test_unpaced_sessions_record_no_pace(clock):
    history, _ = session(clock, 0.01, 0.02, fps=None)
    assert history.action_lateness == [] and history.step_intervals == [] and history.action_lateness_ms is None
    assert clock.sleeps == []


def test_after_a_pause_the_state_is_held_a_period_again(clock):
    log = []
    env = LoggedEnv(gpc.make_env("pendulum"), log)
    learner = SlowLearner(clock, log, 0.01, 0.0)

    class PausesOnce(EveryOther):
        def advise(self, state, action):
            feedback = super().advise(state, action)
            if self.calls == 2:
                self.control.paused = True  # as the keyboard's Space does; the person resumes 5 s later
            return feedback

    teacher = PausesOnce(log, every=100)

    def resume(seconds):
        clock.now += seconds
        if clock.now > 110.0:
            teacher.control.paused = False

    gpc.loop.time.sleep = resume
    history = gpc.teach(env, learner, teacher, 1, seed=0, max_steps=4, fps=10.0)
    np.testing.assert_allclose(history.action_lateness, 0.0, atol=1e-9)
    assert len(history.step_intervals) == 2  # the interval across the pause is not one
