"""Where a search goes: the searched settings, their ranges from the declared constraints, and the task.

``Task`` is what a search optimises (a learner on an env under one or several simulated teachers, scored by
the mean or the worst evaluation return); ``search_space`` the dimensions it searches and where it starts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from gpc.app.common import plural

__all__ = ["COACH_SPAN", "DECADE", "EVAL_SEED", "NOISE_RATIO", "NU_CHOICES", "RANGES", "TUNED", "Dimension", "Task",
           "search_space", "start_space"]


EVAL_SEED = 2_000_000
"""Evaluation episodes of training seed s start at seed EVAL_SEED + s: held out from every training session."""

NOISE_RATIO = "policy_noise_ratio"
"""The searched form of ``policy_noise``: σ_n/√c_p (a trial's ``policy_noise`` is this times √ of its c_p)."""

TUNED: dict[str, tuple[str, ...]] = {
    "gpc": ("policy_variance", "policy_lengthscale", "policy_nu", "human_variance", "human_lengthscale",
            "constant_rate", "threshold", "policy_weights", NOISE_RATIO),
    "gpc-ns": ("policy_variance", "policy_lengthscale", "policy_nu", "human_variance", "human_lengthscale",
               "constant_rate", "threshold", NOISE_RATIO),
    "coach": ("width", "error_magnitude", "human_rate", "constant_rate"),
}
"""The settings a search varies, per learner (the others keep the starting point's values)."""

RANGES: dict[tuple[str, str], tuple[float, float, bool]] = {
    # c_r is declared ≥ 0 and unbounded; the rate it sets is applied to action errors in [0, 1] of the action
    # range, so c_r beyond 1 overshoots, and below 1e-3 it does nothing the GP variances do not.
    ("gpc", "constant_rate"): (1e-3, 1.0, True),
    # σ_thres is a fraction of the policy's prior σ: at 1 or above every correction replaces an entry.
    ("gpc", "threshold"): (0.05, 0.95, False),
    # σ_n/√c_p, the policy's noise against its prior σ: at 1e-3 the policy passes through its dictionary (Table
    # II's 0.01 is near it); at 3 a single correction moves the mean at its state by a tenth of r·h.
    ("gpc", "policy_noise_ratio"): (1e-3, 3.0, True),
    # β and c_c are rates on a model whose values lie in [−1, 1]: beyond 1 a single correction overshoots.
    ("coach", "human_rate"): (0.01, 1.0, True),
    ("coach", "constant_rate"): (1e-3, 1.0, True),
}
"""Search ranges (low, high, log) chosen here for settings whose declared range is unbounded."""
RANGES.update({("gpc-ns", name): r for (learner, name), r in list(RANGES.items()) if learner == "gpc"})

NU_CHOICES = (0.5, 1.5, 2.5)
"""Matérn ν is declared in (0, 100]; the search takes the three values with closed forms that practice uses."""

DECADE = 100.0
"""An unbounded log-scale setting is searched over [x₀/DECADE, x₀·DECADE] around its starting value x₀: two
decades either way, as a first search from Table II's values ran into one decade's bounds (c_p, l_h on Pendulum)."""

COACH_SPAN = 10.0
"""COACH's unbounded settings (the RBF width in centre spacings, e in action units) are searched over one decade
either side: both are already in the units of the task (the grid, the action range)."""


@dataclass(frozen=True)
class Dimension:
    """One searched value: a setting, or one item of a vector setting (``name[i]``).

    Attributes:
        name: the parameter's name in the search.
        low: the smallest value.
        high: the largest value.
        log: searched on a log scale.
        choices: for a categorical value, the values (then low and high are unused).
    """

    name: str
    low: float = 0.0
    high: float = 1.0
    log: bool = False
    choices: tuple[float, ...] = ()

    def clip(self, value: float) -> float:
        """The closest value the dimension allows."""
        if self.choices:
            return min(self.choices, key=lambda c: abs(c - value))
        return float(min(max(value, self.low), self.high))


def _dimension(learner: str, name: str, constraint: Any, start: float) -> Dimension:
    """The search range of one scalar setting from its declared constraint (or ``RANGES``)."""
    if name == "policy_nu":
        return Dimension(name, choices=NU_CHOICES)
    base = name.split("[")[0]
    if (learner, base) in RANGES:
        low, high, log = RANGES[(learner, base)]
        return Dimension(name, low, high, log)
    low, high = getattr(constraint, "low", None), getattr(constraint, "high", None)
    log = bool(getattr(constraint, "log", False)) or base.endswith("weights") or base == "width"
    if low is not None and high is not None:
        return Dimension(name, float(low), float(high), log and low > 0)
    x0 = abs(start) if start else 1.0
    span = COACH_SPAN if learner == "coach" else DECADE
    return Dimension(name, x0 / span, x0 * span, True)


@dataclass(frozen=True)
class Task:
    """What a search optimises: a learner on an env under one simulated teacher.

    Attributes:
        env: the environment.
        learner: gpc, gpc-ns or coach.
        feedback_rate: γ.
        error_rate: e.
        episodes: episodes per training session.
        seeds: training sessions per trial (seeds 0 … seeds−1).
        eval_episodes: no-feedback evaluation episodes per session.
        base: the variant the settings change ("tuned" or "paper").
        start: settings on top of the base where the search starts (from ``--from FILE``).
        objective: "mean" (the mean evaluation return over the seeds) or "worst" (the lowest).
        conditions: several teachers at once, each ``[γ, e, episodes, target]`` (``--condition``): every
            trial teaches each of them on every seed, and scores the smallest margin over its target
            (its mean or worst return minus the target), so that an objective ≥ 0 meets every target. Empty:
            the one teacher of ``feedback_rate``, ``error_rate`` and ``episodes``, scored by its return.
    """

    env: str
    learner: str
    feedback_rate: float
    error_rate: float
    episodes: int
    seeds: int
    eval_episodes: int = 5
    base: str = "tuned"
    start: dict[str, Any] = field(default_factory=dict)
    objective: str = "mean"
    conditions: list[list[float]] = field(default_factory=list)

    @property
    def teachers(self) -> list[tuple[float, float, int]]:
        """Every teacher a trial teaches with: (γ, e, episodes)."""
        if self.conditions:
            return [(float(c[0]), float(c[1]), int(c[2])) for c in self.conditions]
        return [(self.feedback_rate, self.error_rate, self.episodes)]

    def score(self, per_seed: list) -> float:
        """The objective of the seeds' evaluation returns so far (per seed, one per condition if several)."""
        def aggregate(values: list[float]) -> float:
            return float(np.min(values) if self.objective == "worst" else np.mean(values))

        if not self.conditions:
            return aggregate(per_seed)
        return min(aggregate([row[i] for row in per_seed]) - float(c[3]) for i, c in enumerate(self.conditions))

    def describe(self) -> str:
        """The teachers in words, for the progress line and the preset file's comment."""
        if not self.conditions:
            return f"γ = {self.feedback_rate:g}, e = {self.error_rate:g}, {plural(self.episodes, 'episode')}"
        return "; ".join(f"γ = {c[0]:g}, e = {c[1]:g}, {plural(int(c[2]), 'episode')}, target {c[3]:g}"
                         for c in self.conditions)

    @classmethod
    def from_json(cls, data: dict) -> Task:
        """The task ``as_json`` wrote."""
        return cls(**data)

    def as_json(self) -> dict:
        """The task as JSON (``tune.json``)."""
        return asdict(self)

    def same_search(self, other: Task) -> bool:
        """Whether ``other`` asks for the same objective (the one thing a resumed folder must keep)."""
        a, b = self.as_json(), other.as_json()
        return all(a.get(k, "mean") == b.get(k, "mean")
                   for k in ("env", "learner", "feedback_rate", "error_rate", "episodes", "seeds", "eval_episodes",
                             "objective")) and a.get("conditions", []) == b.get("conditions", [])

    @cached_property
    def start_config(self) -> Any:
        """The learner's whole config at the starting point (base preset with ``start``)."""
        from gpc.envs import make_env
        from gpc.registry import make_learner

        env = make_env(self.env)
        try:
            return make_learner(self.learner, env, variant=self.base, **self.start).config
        finally:
            env.close()

    @cached_property
    def obs_dim(self) -> int:
        """The number of state dimensions."""
        from gpc.envs import make_env

        env = make_env(self.env)
        try:
            return int(np.prod(env.observation_space.shape))
        finally:
            env.close()

    def settings(self, params: dict[str, float]) -> dict[str, Any]:
        """The overrides on top of ``base`` for a trial's parameters (with the tied settings)."""
        import dataclasses

        config = self.start_config
        fields = {f.name for f in dataclasses.fields(config)}
        out = dict(self.start)
        vectors: dict[str, dict[int, float]] = {}
        for name, value in params.items():
            if "[" in name:
                base, index = name[:-1].split("[")
                vectors.setdefault(base, {})[int(index)] = float(value)
            else:
                out[name] = float(value)
        for base, items in vectors.items():
            out[base] = [items[i] for i in range(len(items))]
        if NOISE_RATIO in out:  # searched against the prior σ, stored as the setting
            variance = out.get("policy_variance", config.policy_variance)
            out["policy_noise"] = float(out.pop(NOISE_RATIO)) * math.sqrt(variance)
        elif "policy_variance" in fields and "policy_variance" in params:  # the noise follows its variance
            ratio = math.sqrt(out["policy_variance"] / config.policy_variance)
            out["policy_noise"] = config.policy_noise * ratio
        if "human_variance" in fields and "human_variance" in params:
            ratio = math.sqrt(out["human_variance"] / config.human_variance)
            out["human_noise"] = config.human_noise * ratio
        if "policy_weights" in out and "human_weights" in fields:  # the human model's state weights follow
            action = list(config.human_weights[self.obs_dim:]) if config.human_weights else [1.0]
            out["human_weights"] = [*out["policy_weights"], *action]
        return out


def search_space(task: Task) -> tuple[list[Dimension], dict[str, float]]:
    """The searched dimensions and the starting point's value in each (clipped into its range)."""
    space = start_space(task)
    return [dim for dim, _ in space], {dim.name: dim.clip(raw) for dim, raw in space}


def start_space(task: Task) -> list[tuple[Dimension, float]]:
    """Each searched dimension with the starting point's value in it, as the start has it (maybe outside)."""
    import dataclasses

    config = task.start_config
    fields = {f.name: f for f in dataclasses.fields(config)}
    space: list[tuple[Dimension, float]] = []
    for name in TUNED.get(task.learner, ()):
        if name not in fields:
            continue
        constraint = fields[name].metadata.get("constraint")
        value = getattr(config, name)
        if name == "policy_weights" and value is None:
            value = (1.0,) * task.obs_dim
        if isinstance(value, tuple):
            item = getattr(constraint, "item", constraint)
            space += [(_dimension(task.learner, f"{name}[{i}]", item, float(v)), float(v))
                      for i, v in enumerate(value)]
        elif isinstance(value, int | float) and not isinstance(value, bool):
            item = getattr(constraint, "item", constraint)
            space.append((_dimension(task.learner, name, item, float(value)), float(value)))
    if NOISE_RATIO in TUNED.get(task.learner, ()) and "policy_noise" in fields:
        space.append((_dimension(task.learner, NOISE_RATIO, None, 0.0),
                      config.policy_noise / math.sqrt(config.policy_variance)))
    return space
