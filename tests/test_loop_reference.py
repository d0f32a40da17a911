"""The teaching loop learns what it learned before its steps were rescheduled, bit for bit.

``tests/data/loop_reference.npz`` holds what these sessions produced with the loop of commit 2379ef7, which
corrected between ``act`` and ``env.step``: every step's action and feedback, every correction's learning rate,
the returns, and the final policy's predictions at fixed states. The loop now steps the env first and corrects in
the time it would sleep; Alg. 2 executes the action chosen before the feedback, so nothing the learner sees may
change. Nor may a paced session's sharing of the factors with its dashboard worker (``GPC.share``). Regenerate
the file only for a change that is meant to change learning: ``python tests/test_loop_reference.py --write``.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

import gpc
from teachers import OracleTeacher
from teachers.models import Delay, Lapse, ModelledTeacher

REFERENCE = Path(__file__).with_name("data") / "loop_reference.npz"

# name: (env, learner, overrides, teacher options, teach keywords, teacher models)
SESSIONS = {
    "pendulum_gpc": ("pendulum", "gpc", {}, {"feedback_rate": 0.3}, {"episodes": 3}, ()),
    "pendulum_gpc_ns_errors": ("pendulum", "gpc-ns", {}, {"feedback_rate": 0.3, "error_rate": 0.2},
                               {"episodes": 2}, ()),
    "lunar_credit": ("lunarlander", "gpc", {"credit_delay": 3}, {"feedback_rate": 0.3},
                     {"episodes": 2, "max_steps": 150}, ()),
    "cartpole_coach_budget": ("cartpole", "coach", {}, {"feedback_rate": 0.2}, {"episodes": None, "total_steps": 450},
                              ()),
    "pendulum_paced_models": ("pendulum", "gpc", {"max_policy_points": 40, "max_human_points": 60},
                              {"feedback_rate": 0.5}, {"episodes": 2, "max_steps": 120, "fps": 2000.0},
                              (Delay(0.01, sd=0.005), Lapse(0.2))),
}


class _Steps(gpc.Observer):
    def __init__(self):
        self.actions, self.h, self.std = [], [], []

    def on_step(self, event):
        self.actions.append(event.action.action)
        self.h.append(event.h)
        self.std.append(np.concatenate([event.action.policy_std, event.action.human_std]))


def run(name, shared=False):
    """One session of ``SESSIONS``: the arrays the reference file keeps for it (``shared``: with the learner's
    factors in shared memory, as a paced session's dashboard worker reads them)."""
    env_name, learner_name, overrides, teacher_options, keywords, models = SESSIONS[name]
    env = gpc.make_env(env_name)
    learner = gpc.make_learner(learner_name, env, **overrides)
    if shared:
        assert learner.share()
    teacher = OracleTeacher.for_env(env_name, env, seed=0, **teacher_options)
    if models:
        teacher = ModelledTeacher(teacher, models, fps=keywords.get("fps") or 50.0, seed=0)
    steps = _Steps()
    seed = 1 + sorted(SESSIONS).index(name)
    history = gpc.teach(env, learner, teacher, seed=seed, observers=[steps], **keywords)
    low, high = env.observation_space.low.clip(-3, 3), env.observation_space.high.clip(-3, 3)
    states = np.random.default_rng(seed).uniform(low, high, size=(16, learner.observation_dim))
    env.close()
    acts = [learner.act(s) for s in states]
    out = {
        "returns": history.returns,
        "episode_steps": np.array([e.steps for e in history.episodes]),
        "actions": np.array(steps.actions),
        "h": np.array(steps.h),
        "stds": np.array(steps.std),
        "correction_steps": np.array([c.step for c in history.corrections]),
        "correction_rates": np.array([c.rate for c in history.corrections]),
        "final_actions": np.array([a.action for a in acts]),
        "final_stds": np.array([np.concatenate([a.policy_std, a.human_std]) for a in acts]),
        "dictionary_size": np.array(learner.dictionary_size()),
    }
    return {f"{name}/{key}": value for key, value in out.items()}


@pytest.mark.parametrize("name, shared", [(name, False) for name in sorted(SESSIONS)]
                         + [(name, True) for name in sorted(SESSIONS) if SESSIONS[name][1] != "coach"])
def test_the_rescheduled_loop_learns_what_the_old_one_learned(name, shared):
    with np.load(REFERENCE) as stored:
        expected = {key: stored[key] for key in stored.files if key.startswith(f"{name}/")}
    got = run(name, shared)
    assert sorted(got) == sorted(expected)
    assert expected[f"{name}/correction_steps"].size > 5  # the session did learn something
    for key, value in expected.items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)  # bit for bit: NaN only where NaN


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    arrays = {}
    for session in sorted(SESSIONS):
        arrays.update(run(session))
    np.savez_compressed(REFERENCE, **arrays)
    print(f"wrote {REFERENCE} ({REFERENCE.stat().st_size} bytes)")
