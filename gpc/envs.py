"""The benchmark environments: how to make each one and how the dashboard draws it (presets: ``gpc.presets``).

``pendulum`` is gymnasium's ``Pendulum-v1``, ``cartpole`` the continuous Cart-Pole of the COACH code
(registered here as ``gpc/ContinuousCartPole-v0``), ``lunarlander`` gymnasium's ``LunarLander-v3`` with
``continuous=True``. Any other gymnasium id with a ``Box`` action space works with default settings.

Each ``EnvSpec`` also names the 2-D slice of the state space that the dashboard draws (in "view"
coordinates: the pendulum is drawn over angle × angular velocity, not over its cos/sin observation).
``TASKS`` holds, beside them, every per-task constant of the experiments (episodes, a person's pace, the
"solved" return, the margin of "similar", the teachers study's γ), so that every command reads one table.
"""

from __future__ import annotations

import inspect
import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

__all__ = [
    "CARTPOLE_ID",
    "ENVS",
    "TASKS",
    "EnvSpec",
    "TaskConstants",
    "UnknownEnvironment",
    "UnsupportedEnvironment",
    "make_env",
    "person_pace",
    "resolve",
]

CARTPOLE_ID = "gpc/ContinuousCartPole-v0"

if CARTPOLE_ID not in gym.registry:
    # 200-step episodes as in the paper's Cart-Pole-v0.
    gym.register(id=CARTPOLE_ID, entry_point="gpc.cartpole:ContinuousCartPoleEnv", max_episode_steps=200)


class UnknownEnvironment(ValueError):
    """An environment name that is neither ours nor a registered gymnasium id."""


class UnsupportedEnvironment(ValueError):
    """A gymnasium environment whose action space is not a ``Box``."""


def _identity(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _pendulum_to_view(obs: np.ndarray) -> np.ndarray:
    obs = np.atleast_2d(obs)
    return np.column_stack([np.arctan2(obs[:, 1], obs[:, 0]), obs[:, 2]])


def _pendulum_from_view(view: np.ndarray) -> np.ndarray:
    view = np.atleast_2d(view)
    return np.column_stack([np.cos(view[:, 0]), np.sin(view[:, 0]), view[:, 1]])


@dataclass(frozen=True)
class EnvSpec:
    """One benchmark task: how to make it, how to teach it and how to draw it.

    Attributes:
        name: the short name used on the command line.
        gym_id: the gymnasium id.
        make_kwargs: keyword arguments for ``gymnasium.make``.
        view_labels: names (with units) of the view coordinates the maps are drawn in.
        action_labels: a name per action dimension.
        slice_base: the view coordinates at which the dimensions off the slice are held (None: zeros). The
            slice stays fixed for a whole session so that its predictions can be kept up to date incrementally.
        slice_dims: the two view coordinates the maps span.
        slice_range: ((lo, hi), (lo, hi)) of the maps along those coordinates.
        to_view: observations ``(M, d)`` → view coordinates ``(M, v)``.
        from_view: view coordinates → observations.
        reference_return: the reference controller's measured return over 20 seeds, for ``gpc envs``.
        description: one line for ``gpc envs``.
    """

    name: str
    gym_id: str
    make_kwargs: dict = field(default_factory=dict)
    view_labels: tuple[str, ...] = ()
    action_labels: tuple[str, ...] = ()
    slice_base: tuple[float, ...] | None = None
    slice_dims: tuple[int, int] = (0, 1)
    slice_range: tuple[tuple[float, float], tuple[float, float]] = ((-1.0, 1.0), (-1.0, 1.0))
    to_view: Callable[[np.ndarray], np.ndarray] = _identity
    from_view: Callable[[np.ndarray], np.ndarray] = _identity
    reference_return: str = ""
    description: str = ""


ENVS: dict[str, EnvSpec] = {
    "pendulum": EnvSpec(
        name="pendulum",
        gym_id="Pendulum-v1",
        view_labels=("angle θ [rad]", "angular velocity dθ/dt [rad/s]"),
        action_labels=("torque",),
        slice_dims=(0, 1),
        slice_range=((-math.pi, math.pi), (-8.0, 8.0)),
        to_view=_pendulum_to_view,
        from_view=_pendulum_from_view,
        reference_return="-137.4 ± 91.0 (energy pumping + LQR, 20 seeds)",
        description="swing a pendulum up and hold it (Pendulum-v1, torque in [-2, 2])",
    ),
    "cartpole": EnvSpec(
        name="cartpole",
        gym_id=CARTPOLE_ID,
        view_labels=("cart position x [m]", "cart velocity dx/dt [m/s]", "pole angle θ [rad]",
                     "pole angular velocity dθ/dt [rad/s]"),
        action_labels=("force a (×10 N)",),
        slice_dims=(2, 3),
        slice_range=((-0.7, 0.7), (-2.0, 2.0)),
        reference_return="200 ± 0 (LQR, every one of 20 seeds)",
        description="balance a pole on a cart (continuous Cart-Pole, force = 10·a, a in [-1, 1], 200 steps)",
    ),
    "lunarlander": EnvSpec(
        name="lunarlander",
        gym_id="LunarLander-v3",
        make_kwargs={"continuous": True},
        view_labels=("x position", "y position", "x velocity", "y velocity", "angle [rad]",
                     "angular velocity", "left leg contact", "right leg contact"),
        action_labels=("main engine", "lateral engine"),
        slice_dims=(0, 1),
        slice_range=((-1.0, 1.0), (0.0, 1.5)),
        reference_return="282.6 ± 18.7 (gymnasium's heuristic, 20 seeds)",
        description="land between the flags (LunarLander-v3, continuous: main and lateral engines)",
    ),
}


@dataclass(frozen=True)
class TaskConstants:
    """The experiment constants of one benchmark task: every command that needs one reads it here.

    Attributes:
        episodes: episodes per run of the paper's studies (``gpc reproduce``, Sec. IV-A).
        tune_episodes: episodes per session of a ``gpc tune`` search by default: the learning benchmark's
            cells (``benchmarks/learning.py``), which the searches served (Cart-Pole's 10 episodes there, 20 in
            the paper's studies).
        person_pace: steps per second when a person teaches (``gpc teach``, ``gpc study``): an untaught
            episode lasts about five seconds, ten or more reaction times (docs/study.md measures why).
        frame_rate: the env's own frame rate (its ``render_fps``): the clock at which a delay in seconds becomes
            steps in the simulated studies, which run unpaced.
        solved: the training return an episode must reach to count as solved (Gymnasium's thresholds;
            Pendulum has none, −300 is where the pendulum stays up).
        margin: the equivalence margin of "similar" returns: about a tenth of the span between a random
            policy's return and a good one's.
        teacher_gamma: the teachers study's feedback rate γ (Cart-Pole learns from few corrections).
        episode_cost: the relative cost of an episode, to start a sweep's longest runs first.
    """

    episodes: int
    tune_episodes: int
    person_pace: float
    frame_rate: float
    solved: float
    margin: float
    teacher_gamma: float
    episode_cost: float = 1.0


TASKS: dict[str, TaskConstants] = {
    "pendulum": TaskConstants(episodes=30, tune_episodes=30, person_pace=20.0, frame_rate=30.0, solved=-300.0,
                              margin=100.0, teacher_gamma=0.2, episode_cost=2.0),
    "cartpole": TaskConstants(episodes=20, tune_episodes=10, person_pace=12.0, frame_rate=50.0, solved=195.0,
                              margin=20.0, teacher_gamma=0.05),
    "lunarlander": TaskConstants(episodes=50, tune_episodes=50, person_pace=15.0, frame_rate=50.0, solved=200.0,
                                 margin=40.0, teacher_gamma=0.2, episode_cost=10.0),
}


def person_pace(name: str, frame_rate: float | None = None) -> float:
    """Steps per second for a person teaching ``name``: the task's pace, else the env's frame rate (or 30)."""
    if name in TASKS:
        return TASKS[name].person_pace
    return float(frame_rate or 30.0)


def resolve(name: str) -> EnvSpec:
    """The spec for one of our names or any gymnasium id with a Box action space."""
    if name in ENVS:
        return ENVS[name]
    if name not in gym.registry:
        known = ", ".join(ENVS)
        raise UnknownEnvironment(
            f"unknown environment {name!r}: use one of {known}, or any registered gymnasium id "
            "(for example Pendulum-v1 or MountainCarContinuous-v0)"
        )
    for spec in ENVS.values():
        if spec.gym_id == name:
            return spec
    return _generic_spec(name)


def _generic_spec(name: str) -> EnvSpec:
    """A spec for any gymnasium id: the maps span its first two state coordinates over their bounds."""
    try:
        env = gym.make(name)
    except Exception as exc:  # gymnasium raises many kinds (missing extras, bad kwargs): say which env failed
        raise UnknownEnvironment(f"could not make the gymnasium environment {name!r}: {exc}") from exc
    space = env.observation_space
    actions = env.action_space
    documentation = inspect.getdoc(type(env.unwrapped)) or ""
    env.close()
    shape = getattr(space, "shape", None) or (0,)
    d = int(np.prod(shape))
    if not isinstance(space, gym.spaces.Box) or d == 0:
        return EnvSpec(name=name, gym_id=name, description="a gymnasium environment with default settings")
    low, high = np.asarray(space.low, dtype=np.float64).ravel(), np.asarray(space.high, dtype=np.float64).ravel()

    def extent(i: int) -> tuple[float, float]:
        lo, hi = low[i], high[i]
        if np.isfinite(lo) and np.isfinite(hi) and hi > lo and max(abs(lo), abs(hi)) < 1e6:
            return float(lo), float(hi)
        return -1.0, 1.0  # unbounded: a unit window around the origin

    dims = (0, min(1, d - 1))
    k = int(np.prod(getattr(actions, "shape", None) or (0,)))
    return EnvSpec(
        name=name, gym_id=name, description="a gymnasium environment with default settings",
        view_labels=_documented_names(documentation, "Observation Space", d) or tuple(f"state {i}" for i in range(d)),
        action_labels=_documented_names(documentation, "Action Space", k), slice_dims=dims,
        slice_range=(extent(dims[0]), extent(dims[1])),
    )


def _documented_names(documentation: str, section: str, count: int) -> tuple[str, ...]:
    """The coordinates' names from an env's documentation, or () if it does not name all ``count`` of them.

    Gymnasium's spaces carry no names; its environments document them in their class docstring, as a table
    under "## Observation Space" (or "## Action Space") with a "Num" column and a name column (MountainCar:
    "position of the car along the x-axis", "velocity of the car").
    """
    found = re.search(rf"^##\s*{re.escape(section)}\s*$(.*?)(?=^##\s|\Z)", documentation, re.M | re.S)
    if not found or count == 0:
        return ()
    rows = [[cell.strip() for cell in line.strip().strip("|").split("|")]
            for line in found.group(1).splitlines() if line.strip().startswith("|")]
    if len(rows) < 3:
        return ()
    head = [cell.lower() for cell in rows[0]]
    if "num" not in head:
        return ()
    number = head.index("num")
    column = next((i for i, cell in enumerate(head) if i != number and cell in ("observation", "action", "name")),
                  None)
    if column is None:
        return ()
    names = {int(row[number]): row[column] for row in rows[2:]
             if len(row) == len(head) and row[number].isdigit() and row[column]}
    return tuple(names[i] for i in range(count)) if sorted(names) == list(range(count)) else ()


def make_env(spec: EnvSpec | str, render_mode: str | None = None) -> gym.Env:
    """``gymnasium.make`` for a spec, refusing environments whose actions are not a Box."""
    spec = resolve(spec) if isinstance(spec, str) else spec
    if render_mode == "rgb_array":
        # Off-screen frames need no video device; without this SDL complains about a missing runtime dir.
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    env = gym.make(spec.gym_id, render_mode=render_mode, **spec.make_kwargs)
    if not isinstance(env.action_space, gym.spaces.Box):
        env.close()
        raise UnsupportedEnvironment(
            f"{spec.gym_id} has a {type(env.action_space).__name__} action space; GPC corrects continuous "
            "actions and needs a Box (for Cart-Pole use 'cartpole', our continuous version)"
        )
    if not isinstance(env.observation_space, gym.spaces.Box) or len(env.observation_space.shape) != 1:
        env.close()
        raise UnsupportedEnvironment(
            f"{spec.gym_id} has observations of type {env.observation_space}; GPC needs a flat Box of states"
        )
    return env
