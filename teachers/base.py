"""The teacher contract: look at the state and the learner's action, and say "more", "less" or nothing."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from gpc.learner import Action

__all__ = ["Teacher"]


@runtime_checkable
class Teacher(Protocol):
    """Anything that gives corrective feedback.

    ``advise`` returns an int array of the action's shape with values in {-1, 0, +1}: +1 asks for a larger
    action in that dimension, -1 for a smaller one, 0 is no feedback.
    """

    def reset(self, seed: int | None = None) -> None:
        """Called at the start of every episode (with that episode's seed)."""
        ...

    def advise(self, state: np.ndarray, action: Action) -> np.ndarray:
        """Feedback h on ``action`` in ``state``."""
        ...

    def close(self) -> None:
        """Release whatever the teacher holds (listeners, devices)."""
        ...
