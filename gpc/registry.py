"""The learners there are: the one place that spells their names, builds them and loads their files back.

``make_learner("gpc", env)`` builds a learner from its preset (``gpc.presets``) with any overrides;
``load_learner(path)`` reads any policy file; ``LEARNERS`` lists the entries (name, config type, what it is).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from gpc import presets
from gpc.agent import GPC, GPCConfig
from gpc.coach import Coach, CoachConfig, check_env_spaces, default_config
from gpc.envs import EnvSpec, UnsupportedEnvironment, resolve
from gpc.learner import PolicyFileError, read_policy_file
from gpc.protocols import Learner

__all__ = ["LEARNERS", "LearnerEntry", "learner_names", "load_learner", "make_learner"]


@dataclass(frozen=True)
class LearnerEntry:
    """One registered learner.

    Attributes:
        name: what the CLI and the policy files call it.
        config_type: its settings' dataclass.
        description: one line for ``--help``.
        build: (config or None, env, env name, overrides) → the learner; None means "no preset".
        load: a policy file's path → the learner.
    """

    name: str
    config_type: type
    description: str
    build: Callable[[Any, gym.Env, str, dict[str, Any]], Learner]
    load: Callable[[str | Path], Learner]


def _build_gpc(scaling: str) -> Callable[[Any, gym.Env, str, dict[str, Any]], Learner]:
    def build(config: GPCConfig | None, env: gym.Env, name: str, overrides: dict[str, Any]) -> Learner:
        # Without a preset: GPC-NS needs no per-task tuning; GPC-CS falls back to unit weights.
        config = config or GPCConfig(scaling=scaling)
        config = config.replace(**overrides) if overrides else config
        obs_dim = int(np.prod(env.observation_space.shape))
        if config.policy_weights is not None and len(config.policy_weights) != obs_dim:
            raise ValueError(f"policy_weights has {len(config.policy_weights)} values, {name} has {obs_dim} states")
        return GPC(config, obs_dim, env.action_space.low, env.action_space.high, env_id=name)

    return build


def _build_coach(config: CoachConfig | None, env: gym.Env, name: str, overrides: dict[str, Any]) -> Learner:
    check_env_spaces(env, name)
    config = default_config(env, name, **overrides) if config is None else config.replace(**overrides)
    return Coach(config, int(np.size(env.observation_space.low)), env.action_space.low, env.action_space.high,
                 env_id=name)


LEARNERS: dict[str, LearnerEntry] = {
    "gpc": LearnerEntry("gpc", GPCConfig, "GPC with custom input scaling (GPC-CS; the default)",
                        _build_gpc("custom"), GPC.load),
    "gpc-ns": LearnerEntry("gpc-ns", GPCConfig, "GPC with normalized input scaling (GPC-NS)",
                           _build_gpc("normalized"), GPC.load),
    "coach": LearnerEntry("coach", CoachConfig, "the COACH baseline (RBF policy and human model)", _build_coach,
                          Coach.load),
}


def learner_names() -> tuple[str, ...]:
    """The registered learners' names, the default first."""
    return tuple(LEARNERS)


def _entry(name: str) -> LearnerEntry:
    if name not in LEARNERS:
        raise ValueError(f"unknown learner {name!r}: use {', '.join(LEARNERS)}")
    return LEARNERS[name]


def make_learner(name: str, env: gym.Env | str, variant: str = "tuned", **overrides: Any) -> Learner:
    """Build a registered learner for an environment, from its preset or from defaults.

    Args:
        name: the learner: "gpc" (custom scaling), "gpc-ns" (normalized scaling) or "coach".
        env: a gymnasium env (or our name / a gymnasium id, made and closed here).
        variant: "tuned" (our presets) or "paper" (Table II with unit weights).
        **overrides: fields of the learner's config to change.
    """
    entry = _entry(name)
    if isinstance(env, str):
        from gpc.envs import make_env

        made = make_env(env)
        try:
            return make_learner(name, made, variant, **overrides)
        finally:
            made.close()
    if not isinstance(env.action_space, gym.spaces.Box):
        raise UnsupportedEnvironment(
            f"this environment has a {type(env.action_space).__name__} action space; GPC needs a Box"
        )
    gym_id = env.spec.id if env.spec is not None else ""
    spec = resolve(gym_id) if gym_id else EnvSpec(name="custom", gym_id="")
    config = presets.preset(spec.name, name, variant)
    return entry.build(config, env, spec.name, dict(overrides))


def load_learner(path: str | Path) -> Learner:
    """Load a learner of any registered kind from its policy file."""
    header, _ = read_policy_file(path)
    kind = header.get("learner")
    if kind not in LEARNERS:
        raise PolicyFileError(f"{path}: unknown learner {kind!r} (expected {', '.join(LEARNERS)})")
    return LEARNERS[kind].load(path)
