"""One seeded oracle session, then a no-feedback evaluation: what every simulated study and benchmark runs.

``oracle_session`` teaches a learner with the oracle (``OracleTeacher``), optionally under teacher models
(a ``--teacher-model`` spec, ``teachers.spec``), with a feedback rate per episode (``PerEpisodeRate``) or a
budget of corrections per episode (``MatchedFeedback``, the paper's ablation, Table I), and evaluates the final
policy without feedback. ``gpc reproduce``, ``gpc tune`` and ``benchmarks/learning.py`` all run it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gpc.envs import make_env
from gpc.loop import History, Observer, evaluate, teach
from gpc.protocols import Action, Feedback, Learner, Teacher
from gpc.registry import make_learner
from teachers.models import ModelledTeacher
from teachers.oracle import FeedbackSchedule, OracleTeacher
from teachers.spec import parse_teacher_model

__all__ = ["MatchedFeedback", "PerEpisodeRate", "SessionResult", "oracle_session"]


@dataclass(frozen=True)
class SessionResult:
    """What one oracle session produced: the taught learner, its history and its evaluation."""

    learner: Learner
    history: History
    eval_returns: np.ndarray
    seconds: float


def oracle_session(
    env_name: str,
    learner_name: str,
    *,
    feedback_rate: float,
    error_rate: float,
    seed: int,
    episodes: int | None,
    eval_episodes: int,
    eval_seed: int,
    variant: str = "tuned",
    overrides: dict[str, Any] | None = None,
    active_learning: bool = False,
    feedback_rates: tuple[float, ...] = (),
    observers: Callable[[OracleTeacher], list[Observer]] | None = None,
    correction_budget: tuple[int, ...] = (),
    teacher_model: str = "",
    total_steps: int | None = None,
) -> SessionResult:
    """Teach one seeded session with the oracle, then evaluate the final policy without feedback.

    Args:
        env_name: the environment.
        learner_name: a registered learner.
        feedback_rate: γ.
        error_rate: e.
        seed: seeds the session (env, teacher).
        episodes: how many episodes to teach (None: as many as ``total_steps`` allows).
        eval_episodes: how many no-feedback episodes to evaluate on.
        eval_seed: the evaluation episodes' seed.
        variant: "tuned" or "paper" presets.
        overrides: learner settings on top of the preset.
        active_learning: the oracle asks with the learner's query probability.
        feedback_rates: a feedback rate per episode instead of γ (the ablation's iii and iv).
        observers: given the oracle, the observers to attach.
        correction_budget: corrections to give per episode, cumulatively (the ablation's iii and iv); the
            first episode starts at ``feedback_rates[0]``.
        teacher_model: teacher models on top of the oracle (a ``--teacher-model`` spec), at the env's frame
            rate, seeded with ``seed``.
        total_steps: a budget of steps for the whole session (``gpc.teach``'s), or None.
    """
    env = make_env(env_name)
    try:
        learner = make_learner(learner_name, env, variant=variant, **(overrides or {}))
        oracle = OracleTeacher.for_env(env_name, env, feedback_rate=feedback_rate, error_rate=error_rate, seed=seed,
                                       active_learning=active_learning)
        teacher: Teacher = oracle
        if correction_budget:
            teacher = MatchedFeedback(oracle, correction_budget, feedback_rates[0] if feedback_rates else 0.05)
        elif feedback_rates:
            teacher = PerEpisodeRate(oracle, feedback_rates)
        if teacher_model:
            fps = float(env.metadata.get("render_fps") or 30)
            teacher = ModelledTeacher(teacher, parse_teacher_model(teacher_model), fps=fps, seed=seed)
        started = time.perf_counter()
        history = teach(env, learner, teacher, episodes, seed=seed,
                        observers=observers(oracle) if observers else (), total_steps=total_steps)
        returns = evaluate(env, learner, eval_episodes, seed=eval_seed)
        return SessionResult(learner, history, returns, time.perf_counter() - started)
    finally:
        env.close()


class PerEpisodeRate:
    """An oracle whose feedback rate follows a list, one value per episode (the ablation's iii and iv)."""

    def __init__(self, oracle: OracleTeacher, rates: tuple[float, ...]) -> None:
        self.oracle = oracle
        self.rates = rates
        self.control = oracle.control

    def reset(self, seed: int | None = None) -> None:
        """Start an episode at its feedback rate."""
        self.oracle.reset(seed)
        episode = min(max(self.oracle.episode, 0), len(self.rates) - 1)
        self.oracle.schedule = FeedbackSchedule("constant", min(max(self.rates[episode], 0.0), 1.0))

    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        """The oracle's feedback."""
        return self.oracle.advise(state, action)

    def close(self) -> None:
        """Close the oracle."""
        self.oracle.close()


class MatchedFeedback:
    """An oracle that gives, per episode, the corrections it owes: a budget per episode, cumulatively.

    The ablation's iii and iv (``follow_up`` of ``gpc reproduce``'s sweep): a shortfall carries over, nothing
    beyond what is owed is given. Each episode's γ is what is owed over the wrong actions of the last episode
    (the first episode's is the paired case's effective γ), so that the corrections spread over the episode
    instead of its first steps.
    """

    def __init__(self, oracle: OracleTeacher, budget: tuple[int, ...], first_rate: float) -> None:
        self.oracle = oracle
        self.budget = budget
        self.control = oracle.control
        self._first_rate = first_rate
        self._owed = 0
        self._wrong_last = 0

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: add its budget to what is owed and set γ to spread it over the episode."""
        started = self.oracle.episode >= 0
        self._wrong_last = self.oracle.wrong_actions
        self.oracle.reset(seed)
        episode = min(max(self.oracle.episode, 0), len(self.budget) - 1)
        self._owed += self.budget[episode]
        rate = self._first_rate if not started else (self._owed / self._wrong_last if self._wrong_last else 1.0)
        self.oracle.schedule = FeedbackSchedule("constant", min(max(rate, 0.0), 1.0))

    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        """The oracle's feedback while corrections are owed, none beyond."""
        feedback = self.oracle.advise(state, action)
        given = int(np.count_nonzero(feedback.h))
        if given > self._owed:
            return Feedback(np.zeros_like(feedback.h), feedback.sources)
        self._owed -= given
        return feedback

    def close(self) -> None:
        """Close the oracle."""
        self.oracle.close()
