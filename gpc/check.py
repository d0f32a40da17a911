"""``check_learner``: does a learner keep the contract the loop and its observers rely on?

After Gymnasium's ``utils/env_checker.py``: small ``check_*`` functions, each raising a
``LearnerContractError`` whose message names what was expected, what arrived and the likely cause.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from gpc.protocols import Action, Learner, Update
from gpc.registry import load_learner

__all__ = ["LearnerContractError", "check_learner"]


class LearnerContractError(AssertionError):
    """A learner that breaks the contract of ``gpc.Learner``."""


def _fail(name: str, message: str) -> LearnerContractError:
    return LearnerContractError(f"{name}: {message}")


def check_learner(learner: Learner, env: Any, steps: int = 30, seed: int = 0) -> None:
    """Check a learner against the contract on states of ``env``; raises ``LearnerContractError``.

    It acts on ``steps`` states of one episode, corrects it along the way (so the learner changes), and
    checks: the attributes the loop and observers read; ``act``'s shapes, bounds and finiteness; that h = 0
    changes nothing; that feedback outside {-1, 0, +1}, feedback of the wrong shape and non-finite states are
    refused with ``ValueError``; the learning-rate range; and that save → load gives identical actions.
    The learner is changed by the corrections (pass a fresh one).

    Args:
        learner: the learner to check.
        env: a gymnasium env it is built for.
        steps: how many states to visit.
        seed: the episode's seed.
    """
    name = type(learner).__name__
    check_attributes(learner, name)
    states = _visit(env, learner, steps, seed)
    for state in states[:3]:
        check_action(learner, state, name)
    check_no_feedback_changes_nothing(learner, states, name)
    rng = np.random.default_rng(seed)
    for state in states[::3]:
        h = rng.integers(-1, 2, size=learner.action_low.size)
        h[0] = 1 if not h.any() else h[0]
        check_update(learner, learner.correct(state, learner.act(state).action, h), h, name)
    check_refuses_bad_input(learner, states[0], name)
    check_rate_range(learner, name)
    check_save_load(learner, states, name)


def check_attributes(learner: Learner, name: str) -> None:
    """The names and bounds every learner exposes."""
    for attribute in ("name", "env_id", "observation_dim", "action_low", "action_high", "config", "corrections",
                      "has_gp_maps", "remembers_acts"):
        if not hasattr(learner, attribute):
            raise _fail(name, f"has no attribute {attribute!r} (see gpc.Learner)")
    low, high = np.asarray(learner.action_low), np.asarray(learner.action_high)
    if low.ndim != 1 or low.shape != high.shape or not np.all(low < high):
        raise _fail(name, f"action bounds must be two (k,) arrays with low < high, got {low} and {high}")
    if learner.has_gp_maps and not (hasattr(learner, "policies") and hasattr(learner, "human_models")):
        raise _fail(name, "has_gp_maps is true but it has no policies and human_models GPs for the maps")


def check_action(learner: Learner, state: np.ndarray, name: str) -> Action:
    """``act`` returns an ``Action`` with (k,) fields and a finite action within the bounds."""
    action = learner.act(state)
    if not isinstance(action, Action):
        raise _fail(name, f"act() must return a gpc.Action, got {type(action).__name__}")
    k = learner.action_low.size
    for field in ("action", "policy_std", "human_std", "query_probability"):
        value = np.asarray(getattr(action, field))
        if value.shape != (k,):
            raise _fail(name, f"act().{field} must have shape ({k},), got {value.shape}")
    a = np.asarray(action.action)
    if not np.all(np.isfinite(a)):
        raise _fail(name, f"act() returned a non-finite action {a} in state {state}")
    if np.any(a < learner.action_low) or np.any(a > learner.action_high):
        raise _fail(name, f"act() returned {a}, outside the bounds [{learner.action_low}, {learner.action_high}]")
    q = np.asarray(action.query_probability)
    if np.any(np.isfinite(q) & ((q < 0) | (q > 1))):
        raise _fail(name, f"act().query_probability must lie in [0, 1] (or be NaN), got {q}")
    return action


def check_no_feedback_changes_nothing(learner: Learner, states: list[np.ndarray], name: str) -> None:
    """A correction with h = 0 everywhere leaves every action as it was."""
    before = [learner.act(s).action.copy() for s in states]
    corrections = learner.corrections
    zero = np.zeros(learner.action_low.size, dtype=int)
    update = learner.correct(states[0], before[0], zero)
    check_update(learner, update, zero, name)
    after = [learner.act(s).action for s in states]
    if learner.corrections != corrections:
        raise _fail(name, "a correction with h = 0 counted as a correction")
    if not all(np.array_equal(a, b) for a, b in zip(before, after, strict=True)):
        raise _fail(name, "a correction with h = 0 changed the policy")


def check_update(learner: Learner, update: Update, h: np.ndarray, name: str) -> None:
    """``correct`` returns an ``Update`` with (k,) fields and a finite rate where h ≠ 0."""
    if not isinstance(update, Update):
        raise _fail(name, f"correct() must return a gpc.Update, got {type(update).__name__}")
    k = learner.action_low.size
    for field in ("rate", "replaced", "index", "target"):
        if np.asarray(getattr(update, field)).shape != (k,):
            raise _fail(name, f"correct().{field} must have shape ({k},), got {np.shape(getattr(update, field))}")
    given = np.asarray(h) != 0
    if not np.all(np.isfinite(np.asarray(update.rate)[given])):
        raise _fail(name, f"correct() returned a non-finite learning rate {update.rate} for feedback {h}")


def check_refuses_bad_input(learner: Learner, state: np.ndarray, name: str) -> None:
    """Feedback outside {-1, 0, +1}, of the wrong shape, and non-finite states and actions raise ``ValueError``."""
    k = learner.action_low.size
    action = learner.act(state).action
    before = learner.corrections
    bad_state = np.array(state, dtype=np.float64)
    bad_state[0] = np.nan
    bad_action = np.array(action, dtype=np.float64)
    bad_action[-1] = np.nan
    cases = {
        "feedback of 2": (state, action, np.full(k, 2)),
        f"feedback of {k + 1} dimensions": (state, action, np.ones(k + 1, dtype=int)),
        "a NaN state": (bad_state, action, np.ones(k, dtype=int)),
        "a NaN in the last action dimension": (state, bad_action, np.ones(k, dtype=int)),
    }
    for what, (s, a, h) in cases.items():
        try:
            learner.correct(s, a, h)
        except ValueError:
            continue
        raise _fail(name, f"correct() accepted {what}; it must raise ValueError before changing anything")
    try:
        learner.act(bad_state)
    except ValueError:
        pass
    else:
        raise _fail(name, "act() accepted a NaN state; it must raise ValueError")
    if learner.corrections != before:
        raise _fail(name, "a refused correction still counted as a correction")


def check_rate_range(learner: Learner, name: str) -> None:
    """``learning_rate_range`` is two finite numbers, low ≤ high."""
    low, high = learner.learning_rate_range()
    if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high):
        raise _fail(name, f"learning_rate_range() must be two finite numbers 0 ≤ low ≤ high, got {low}, {high}")


def check_save_load(learner: Learner, states: list[np.ndarray], name: str) -> None:
    """A saved and reloaded learner acts exactly as the original on every visited state."""
    with tempfile.TemporaryDirectory() as folder:
        path = learner.save(Path(folder) / "policy.npz")
        loaded = load_learner(path)
    if type(loaded) is not type(learner) or loaded.config != learner.config:
        raise _fail(name, "save → load gave a learner of another kind or with other settings")
    for s in states:
        a, b = learner.act(s).action, loaded.act(s).action
        if not np.array_equal(a, b):
            raise _fail(name, f"save → load changed the action in state {s}: {a} became {b}")


def _visit(env: Any, learner: Learner, steps: int, seed: int) -> list[np.ndarray]:
    """States of one episode driven by the learner's own actions (reset when it ends)."""
    states = []
    state, _ = env.reset(seed=seed)
    while len(states) < steps:
        states.append(np.array(state, dtype=np.float64))
        action = learner.act(state).action
        state, _, terminated, truncated, _ = env.step(action.astype(env.action_space.dtype))
        if terminated or truncated:
            state, _ = env.reset(seed=seed + len(states))
    return states
