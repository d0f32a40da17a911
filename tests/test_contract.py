"""One contract suite for every registered learner (``gpc.check_learner``), and the checker's own failures."""

import numpy as np
import pytest

import gpc
from gpc.check import LearnerContractError, check_learner
from gpc.learner import PolicyFileError
from gpc.registry import LEARNERS, load_learner


@pytest.mark.parametrize("env_name", ["pendulum", "lunarlander"])
@pytest.mark.parametrize("learner_name", list(LEARNERS))
def test_every_registered_learner_keeps_the_contract(learner_name, env_name):
    env = gpc.make_env(env_name)
    try:
        learner = gpc.make_learner(learner_name, env)
        assert isinstance(learner, gpc.Learner)
        check_learner(learner, env, steps=20)
    finally:
        env.close()


def test_the_checker_names_a_learner_that_ignores_nan_states():
    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("coach", env)
    original = learner._state

    def lenient(state):  # the old COACH: any state goes, NaN included
        return np.asarray(state, dtype=np.float64).reshape(-1)

    learner._state = lenient
    with pytest.raises(LearnerContractError, match="accepted a NaN state"):
        check_learner(learner, env, steps=10)
    learner._state = original
    env.close()


def test_the_checker_names_a_learner_whose_actions_leave_the_bounds():
    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    act = learner.act

    def overshoot(state):
        a = act(state)
        return gpc.Action(a.action + 10.0, a.policy_std, a.human_std, a.query_probability)

    learner.act = overshoot
    with pytest.raises(LearnerContractError, match="outside the bounds"):
        check_learner(learner, env, steps=5)
    env.close()


def test_a_refused_correction_changes_nothing_in_any_dimension():
    env = gpc.make_env("lunarlander")
    for name in LEARNERS:
        learner = gpc.make_learner(name, env)
        state, _ = env.reset(seed=0)
        before = learner.act(state).action.copy()
        with pytest.raises(ValueError, match="finite"):
            learner.correct(state, np.array([0.0, np.nan]), np.array([1, 1]))
        np.testing.assert_array_equal(learner.act(state).action, before)
        assert learner.corrections == 0
    env.close()


@pytest.mark.parametrize("learner_name", list(LEARNERS))
def test_damaged_policy_files_are_refused_with_the_fault_named(tmp_path, learner_name):
    with pytest.raises(PolicyFileError, match="no such policy file"):
        load_learner(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip file")
    with pytest.raises(PolicyFileError, match="junk.npz: not a policy file"):
        load_learner(junk)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    with pytest.raises(PolicyFileError, match="not a gpc policy"):
        load_learner(foreign)
    env = gpc.make_env("pendulum")
    learner = gpc.make_learner(learner_name, env)
    state, _ = env.reset(seed=0)
    learner.correct(state, learner.act(state).action, np.array([1]))
    env.close()
    good = learner.save(tmp_path / "good.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(PolicyFileError, match="truncated"):
        load_learner(truncated)
