"""The contracts between the loop, its learners and its teachers, as typed protocols and small value objects.

A learner (GPC, GPC-NS, COACH, or one of your own) acts and learns from corrections; a teacher looks at the
state and the action and says "more", "less" or nothing, and may steer the session (pause it, end an episode,
end the session) through its ``control``. ``gpc.check_learner`` checks a learner against this contract.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Action", "Feedback", "Learner", "SessionControl", "Teacher", "Update"]


@dataclass(frozen=True)
class Action:
    """What a learner does in a state. Every field has one entry per action dimension ``(k,)``.

    Attributes:
        action: the action sent to the environment, clipped to its bounds.
        policy_std: σ_p(s), the policy's uncertainty (NaN where a learner has no such notion).
        human_std: σ_h(s, a), the human model's uncertainty at the action taken (NaN where not applicable).
        query_probability: the active-learning probability c_a·σ_h + γ_c of asking for feedback (eq. 9; NaN
            where a learner cannot ask).
    """

    action: np.ndarray
    policy_std: np.ndarray
    human_std: np.ndarray
    query_probability: np.ndarray


@dataclass(frozen=True)
class Update:
    """What a correction did, per action dimension ``(k,)``; dimensions without feedback hold NaN / False / -1.

    Attributes:
        rate: the learning rate r used (Alg. 2, line 8).
        replaced: True where the new dictionary entry replaced the nearest one (Alg. 3), False where appended.
        index: the entry's index in the policy dictionary after the update.
        target: the corrected action a + r·h that entered the dictionary.
        credit_delay: with credit assignment, how many steps back the correction was applied (the teacher's
            delay as the learner believes it, and any lead); NaN without.
    """

    rate: np.ndarray
    replaced: np.ndarray
    index: np.ndarray
    target: np.ndarray
    credit_delay: float = float("nan")


@dataclass(frozen=True)
class Feedback:
    """A teacher's answer to one action.

    Attributes:
        h: the feedback ``(k,)`` of ints in {-1, 0, +1}: +1 asks for a larger action in that dimension, -1 for
            a smaller one, 0 is no feedback.
        sources: who gave each dimension's feedback ("oracle", "person", or "" where none), or empty where the
            teacher does not say.
    """

    h: np.ndarray
    sources: tuple[str, ...] = ()

    @property
    def given(self) -> bool:
        """Whether any dimension has feedback."""
        return bool(self.h.any())


@dataclass
class SessionControl:
    """How a teacher steers the session; the loop reads it before and after every step.

    Attributes:
        paused: hold the session without stepping (the keyboard's Space).
        end_episode: end the current episode after this step (Backspace); the loop clears it at every reset.
        end_session: end the session after this step (Escape), as Ctrl-C does.
    """

    paused: bool = False
    end_episode: bool = False
    end_session: bool = False


@runtime_checkable
class Learner(Protocol):
    """The contract between the teaching loop (and its observers) and any learner.

    Attributes:
        name: the registry name ("gpc", "gpc-ns", "coach").
        env_id: the environment the learner is for.
        observation_dim: the state dimension d.
        action_low: lower action bounds ``(k,)``.
        action_high: upper action bounds ``(k,)``.
        config: the learner's settings (a frozen dataclass).
        corrections: how many corrections (steps with any h ≠ 0) it has taken.
        has_gp_maps: whether it keeps GPs whose maps the dashboard can draw (``policies``, ``human_models``).
        remembers_acts: whether a correction depends on the states ``act`` saw before it (credit assignment),
            so that a copy of the learner must see every ``act`` to learn the same.
    """

    name: str
    env_id: str
    observation_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    config: Any
    corrections: int
    has_gp_maps: bool
    remembers_acts: bool

    def act(self, state: np.ndarray) -> Action:
        """The action in ``state`` and the uncertainties that go with it."""
        ...

    def correct(self, state: np.ndarray, action: np.ndarray, h: np.ndarray) -> Update:
        """Learn from feedback h ∈ {-1, 0, +1}ᵏ on ``action`` taken in ``state``."""
        ...

    def new_episode(self) -> None:
        """An episode starts: forget whatever ties the next steps to the last ones."""
        ...

    def learning_rate_range(self) -> tuple[float, float]:
        """The smallest and largest learning rate a correction can use (the learning-rate map's scale)."""
        ...

    def save(self, path: str | Path) -> Path:
        """Write the learner to a ``.npz`` policy file; returns the path written."""
        ...

    def dictionary_size(self) -> int:
        """The number of points in the policy's dictionary (summed over action dimensions)."""
        ...


@runtime_checkable
class Teacher(Protocol):
    """Anything that gives corrective feedback.

    Attributes:
        control: how the teacher steers the session (a simulated teacher never touches it).
    """

    control: SessionControl

    def reset(self, seed: int | None = None) -> None:
        """Called at the start of every episode (with that episode's seed)."""
        ...

    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        """Feedback on ``action`` in ``state``."""
        ...

    def close(self) -> None:
        """Release whatever the teacher holds (listeners, devices)."""
        ...
