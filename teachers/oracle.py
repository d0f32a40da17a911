"""Simulated teachers ("oracles"): corrective feedback from a reference controller.

The protocol (the paper, Sec. IV-A, with the COACH-family conventions of Celemin et al. 2018 explicit):
per action dimension, if |a − a*(s)| > δ the oracle corrects with probability γ (or, with active learning,
with the learner's query probability c_a·σ_h + γ_c); the feedback is h = sign(a* − a), flipped with
probability e (erroneous feedback). Everything is drawn from one seeded generator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gpc.protocols import Action, Feedback, SessionControl
from gpc.settings import Options, Real, check

__all__ = ["FeedbackSchedule", "OracleTeacher", "parse_schedule"]

_PROBABILITY = Real(0.0, 1.0)


@dataclass(frozen=True)
class FeedbackSchedule:
    """The feedback rate γ as a function of the episode index t.

    Attributes:
        kind: "constant" (γ), "exponential" (γ·e^(−τ·t), as in D-COACH) or "linear" (γ·max(0, 1 − t/T), the
            linear decay of PPMP).
        rate: γ, the rate at t = 0.
        tau: τ for the exponential decay (per episode).
        horizon: T for the linear decay (episodes until the rate reaches 0).
    """

    kind: str = "constant"
    rate: float = 0.05
    tau: float = 0.0
    horizon: float = 1.0

    def __post_init__(self) -> None:
        check("the feedback schedule", self.kind, Options(("constant", "exponential", "linear")))
        object.__setattr__(self, "rate", check("a feedback rate", self.rate, _PROBABILITY))
        object.__setattr__(self, "tau", check("the decay rate tau", self.tau, Real(0.0, None)))
        object.__setattr__(self, "horizon", check("the decay horizon", self.horizon, Real(0.0, None, low_open=True)))

    def at(self, episode: int) -> float:
        """γ in episode ``episode`` (0-based)."""
        if self.kind == "exponential":
            return self.rate * math.exp(-self.tau * episode)
        if self.kind == "linear":
            return self.rate * max(0.0, 1.0 - episode / self.horizon)
        return self.rate


def parse_schedule(text: str, rate: float) -> FeedbackSchedule:
    """Read ``constant``, ``exp:TAU`` or ``linear:EPISODES`` (the CLI's ``--feedback-schedule``)."""
    kind, _, arg = text.partition(":")
    if kind == "constant" and not arg:
        return FeedbackSchedule("constant", rate)
    if kind not in ("exp", "exponential", "linear"):
        raise ValueError(f"bad feedback schedule {text!r}: expected constant, exp:TAU or linear:EPISODES")
    try:
        value = float(arg)
    except ValueError:
        what = ("episodes until γ reaches 0, e.g. linear:20" if kind == "linear"
                else "the decay per episode, e.g. exp:0.1")
        raise ValueError(f"bad feedback schedule {text!r}: {kind}: takes a number ({what})") from None
    try:
        if kind == "linear":
            return FeedbackSchedule("linear", rate, horizon=value)
        return FeedbackSchedule("exponential", rate, tau=value)
    except ValueError as exc:
        raise ValueError(f"bad feedback schedule {text!r}: {exc}") from exc


class OracleTeacher:
    """A simulated teacher that knows a reference controller.

    Args:
        reference: any callable state → action, the controller the teacher has in mind.
        action_low: lower action bounds ``(k,)`` (for the default dead-zone).
        action_high: upper action bounds ``(k,)``.
        feedback_rate: γ, the probability of correcting a wrong action (or a ``FeedbackSchedule``).
        error_rate: e, the probability that a given correction points the wrong way.
        delta: the dead-zone δ per dimension: a scalar fraction of each dimension's range (default 5%),
            or an array of absolute values ``(k,)``.
        seed: seeds the generator; ``reset(seed)`` reseeds it per episode.
        active_learning: ask with the learner's query probability instead of γ.

    Attributes:
        action_range: the width of each action dimension, high − low ``(k,)``.
        episode: the index of the current episode (counted by ``reset``).
        wrong_actions: in this episode, how many (step, dimension) pairs were outside the dead-zone.
        asked_probability: the sum of the feedback probabilities used on those pairs; divided by
            ``wrong_actions`` it is the episode's effective γ (with active learning, the mean c_a·σ_h + γ_c).
    """

    def __init__(
        self,
        reference: Callable[[np.ndarray], np.ndarray],
        action_low: np.ndarray,
        action_high: np.ndarray,
        feedback_rate: float | FeedbackSchedule = 0.05,
        error_rate: float = 0.0,
        delta: float | np.ndarray = 0.05,
        seed: int | None = 0,
        active_learning: bool = False,
    ) -> None:
        if not callable(reference):
            raise TypeError(f"the reference must be a callable state -> action, got {reference!r}")
        self.reference = reference
        low = np.asarray(action_low, dtype=np.float64).reshape(-1)
        high = np.asarray(action_high, dtype=np.float64).reshape(-1)
        if not isinstance(feedback_rate, FeedbackSchedule):
            feedback_rate = FeedbackSchedule("constant", float(feedback_rate))
        self.schedule = feedback_rate
        self.error_rate = check("the error rate", error_rate, _PROBABILITY)
        delta_arr = np.asarray(delta, dtype=np.float64)
        self.action_range = high - low
        self.delta = delta_arr * self.action_range if delta_arr.ndim == 0 else delta_arr.reshape(-1)
        if self.delta.shape != low.shape or not np.all(self.delta >= 0):
            raise ValueError(f"delta must be a fraction or one non-negative value per action dimension, got {delta}")
        self.active_learning = bool(active_learning)
        self.control = SessionControl()
        self.episode = -1
        self.wrong_actions = 0
        self.asked_probability = 0.0
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: advance the schedule and, given a seed, reseed the generator."""
        self.episode += 1
        self.wrong_actions = 0
        self.asked_probability = 0.0
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    @classmethod
    def for_env(cls, env_name: str, env: Any, **options: Any) -> OracleTeacher:
        """The oracle of one of our environments, with its reference controller and the env's action bounds.

        Args:
            env_name: pendulum, cartpole or lunarlander (the tasks with a reference controller).
            env: the gymnasium env (its action space gives the bounds).
            **options: the constructor's other arguments (``feedback_rate``, ``error_rate``, ``seed``, ...).
        """
        from teachers.references import REFERENCES

        if env_name not in REFERENCES:
            raise ValueError(
                f"the oracle needs a reference controller and {env_name} has none (have: {', '.join(REFERENCES)}); "
                "pass one through the Python API: OracleTeacher(reference=...)"
            )
        return cls(REFERENCES[env_name], env.action_space.low, env.action_space.high, **options)

    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        """H = sign(a* − a) where |a − a*| > δ, given with probability γ (or q), flipped with probability e."""
        a = np.asarray(action.action, dtype=np.float64).reshape(-1)
        target = np.asarray(self.reference(state), dtype=np.float64).reshape(-1)
        if target.shape != a.shape:
            raise ValueError(f"the reference returned an action of shape {target.shape}, expected {a.shape}")
        # Draw both numbers for every dimension every step, so the stream does not depend on the learner.
        ask, flip = self._rng.random(a.size), self._rng.random(a.size)
        if self.active_learning:
            probability = np.nan_to_num(np.asarray(action.query_probability, dtype=np.float64), nan=0.0)
        else:
            probability = np.full(a.size, self.schedule.at(max(self.episode, 0)))
        wrong = np.abs(target - a) > self.delta
        self.wrong_actions += int(wrong.sum())
        self.asked_probability += float(np.sum(np.clip(probability, 0.0, 1.0)[wrong]))
        h = np.where(wrong & (ask < probability), np.sign(target - a), 0.0).astype(int)
        return Feedback(np.where(flip < self.error_rate, -h, h))

    def close(self) -> None:
        """Nothing to release."""
