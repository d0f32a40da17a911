"""``gpc tune ENV``: a hyper-parameter search for a learner under a simulated teacher.

A trial is one set of settings. It teaches ``--seeds K`` seeded sessions with the oracle (training seeds
0 … K−1, each ``--episodes`` long, at ``--feedback-rate`` γ and ``--error-rate`` e) and evaluates each final
policy without feedback on held-out evaluation seeds (``EVAL_SEED + seed``, which no training session and
no benchmark uses); the objective is the mean evaluation return over the K sessions (``--objective mean``), or
the worst of them (``--objective worst``, for a target every seed must meet). After each session the running
objective is reported, and a trial that is doing worse than the others at the same point is stopped early.

The search is model-based: Optuna's TPE sampler, started from the current preset (or ``--from paper``, or a
preset file), with a median pruner on the local backend (in this process, one trial at a time; without
Optuna installed, a seeded random search with the same median rule); on ``--backend ray`` the same TPE
through Ray Tune's ``OptunaSearch`` with ASHA early stopping, several trials at once on a local Ray or a
cluster.

Where the search goes (``search_space``): every field named in ``TUNED`` of the learner's config, over the
range its ``setting`` declares, on a log scale where it declares one (variances, length-scales) and for the
GPC-CS weights (scales, like length-scales). Where the declared range is unbounded, ``RANGES`` chooses one
(and says why), or the search spans two decades either side of the starting value (``DECADE``): the scale
of a variance or length-scale depends on the task's units, which the starting preset fixes, and the best
values found lie up to a decade and more from Table II's. The policy's noise is searched as its ratio to the
prior σ, σ_n/√c_p (``policy_noise_ratio``): Table II's rows set it to 0.01, so that the policy passes through
its dictionary, but with wrong feedback a policy that averages neighbouring corrections learns more often
(Cart-Pole's preset at γ = 0.05, e = 0.2, on 200 seeds: 70 % of them reach 200 at a ratio of 1, 58 % at
0.01). The human model's noise follows its variance (only σ_h enters the algorithm, and its noise made no
measurable difference), and its state weights follow the policy's (as in every preset), so the search spends
no trials on them.

Everything lands in ``--out DIR``: ``tune.json`` (the task), ``trials.jsonl`` (one line per finished trial,
written as it finishes: a second call with the same folder resumes, feeding the finished trials to the
searcher), ``trials.csv`` (every trial), ``best.toml`` (the best settings as a preset file, for ``gpc teach
--preset``, ``gpc reproduce --preset`` and ``gpc tune --from``) and ``tune.rrd`` (the objective per trial,
the best so far, and each setting against the objective).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from gpc import presets as preset_table
from gpc.app.backends import BACKENDS, RayBackend, require_ray
from gpc.app.common import EXIT_INTERRUPTED, CLIError, StopFlag, plural, positive, probability
from gpc.envs import TASKS

__all__ = ["EVAL_SEED", "NOISE_RATIO", "RANGES", "TUNED", "Dimension", "Task", "add_tune", "cmd_tune",
           "read_trials", "run_trial", "search_space"]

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
    space = _space(task)
    return [dim for dim, _ in space], {dim.name: dim.clip(raw) for dim, raw in space}


def _space(task: Task) -> list[tuple[Dimension, float]]:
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


# ------------------------------------------------------------------------------------------ one trial
def run_trial(task: Task, params: dict[str, float], report: Callable[[list[float]], bool] | None = None) -> dict:
    """Teach and evaluate the task's training seeds with these parameters, one after another.

    Args:
        task: what to optimise.
        params: the trial's values of the searched dimensions.
        report: called after each seed with the returns so far (one per seed); True stops the trial (pruned).

    Returns:
        ``{"per_seed": [...], "objective": the task's score of them, "pruned": bool}``.
    """
    from teachers.session import oracle_session

    settings = task.settings(params)
    per_seed: list = []
    for seed in range(task.seeds):
        # Seed by seed, every condition: a trial poor under any teacher can be stopped after the first seeds.
        row = []
        for rate, error, episodes in task.teachers:
            result = oracle_session(task.env, task.learner, feedback_rate=rate, error_rate=error, seed=seed,
                                    episodes=episodes, eval_episodes=task.eval_episodes,
                                    eval_seed=EVAL_SEED + seed, variant=task.base, overrides=settings)
            row.append(float(np.mean(result.eval_returns)))
        per_seed.append(row if task.conditions else row[0])
        if report is not None and report(list(per_seed)) and len(per_seed) < task.seeds:
            return {"per_seed": per_seed, "objective": task.score(per_seed), "pruned": True}
    return {"per_seed": per_seed, "objective": task.score(per_seed), "pruned": False}


# ------------------------------------------------------------------------------------------ searchers
def _warmup(seeds: int) -> int:
    """Seeds a trial runs before it may be stopped: one seed alone says little, unless a trial has only two."""
    return 1 if seeds > 2 else 0


def _tpe(optuna: Any, seed: int) -> Any:
    """Optuna's TPE as both backends use it: 10 random trials first, then a multivariate model of the settings.

    A resumed search passes the search seed plus the trials already done, so that its random draws are not
    those of the first call again.
    """
    import warnings

    with warnings.catch_warnings():  # multivariate TPE is marked experimental
        warnings.simplefilter("ignore")
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=10, multivariate=True, constant_liar=True)


class _OptunaSearcher:
    """TPE with a median pruner, in this process (ask/tell)."""

    def __init__(self, dims: list[Dimension], start: dict[str, float], prior: list[dict], seed: int,
                 seeds: int, score: Callable[[list[float]], float]) -> None:
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self.optuna = optuna
        self.dists = {d.name: (optuna.distributions.CategoricalDistribution(list(d.choices)) if d.choices else
                               optuna.distributions.FloatDistribution(d.low, d.high, log=d.log)) for d in dims}
        self.study = optuna.create_study(
            direction="maximize", sampler=_tpe(optuna, seed + len(prior)),
            pruner=optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=_warmup(seeds)))
        for record in prior:
            params = {k: v for k, v in record["params"].items() if k in self.dists}
            if set(params) != set(self.dists):
                continue
            steps = record["per_seed"]
            running = {i: score(steps[:i + 1]) for i in range(len(steps))}
            state = optuna.trial.TrialState.PRUNED if record["state"] == "pruned" else \
                optuna.trial.TrialState.COMPLETE
            self.study.add_trial(optuna.trial.create_trial(
                params=params, distributions=self.dists, state=state, intermediate_values=running,
                value=record["objective"] if state == optuna.trial.TrialState.COMPLETE else None))
        if not prior:
            self.study.enqueue_trial(start)

    def ask(self) -> tuple[Any, dict[str, float]]:
        trial = self.study.ask(self.dists)
        return trial, dict(trial.params)

    def report(self, trial: Any, step: int, value: float) -> bool:
        trial.report(value, step - 1)  # Optuna counts from 0 (and keeps the first n_warmup_steps)
        return trial.should_prune()

    def tell(self, trial: Any, outcome: dict | None) -> None:
        if outcome is None:
            self.study.tell(trial, state=self.optuna.trial.TrialState.FAIL)
        elif outcome["pruned"]:
            self.study.tell(trial, state=self.optuna.trial.TrialState.PRUNED)
        else:
            self.study.tell(trial, outcome["objective"])


class _RandomSearcher:
    """Without Optuna: seeded random points (log-uniform where the dimension is), the median stopping rule.

    A trial is stopped after a seed when its running objective is below the median of the finished trials'
    running objectives after the same seed (once five trials have finished), as Optuna's median pruner does.
    """

    def __init__(self, dims: list[Dimension], start: dict[str, float], prior: list[dict], seed: int,
                 seeds: int, score: Callable[[list[float]], float]) -> None:
        self.dims = dims
        self.start = start
        self.seed = seed
        self.seeds = seeds
        self.count = len(prior)
        self.score = score
        self.curves = [[score(r["per_seed"][:i + 1]) for i in range(len(r["per_seed"]))]
                       for r in prior if r["state"] == "complete"]

    def ask(self) -> tuple[Any, dict[str, float]]:
        number = self.count
        self.count += 1
        if number == 0:
            return number, dict(self.start)
        rng = np.random.default_rng([self.seed, number])
        params = {}
        for d in self.dims:
            if d.choices:
                params[d.name] = float(d.choices[int(rng.integers(len(d.choices)))])
            elif d.log:
                params[d.name] = float(math.exp(rng.uniform(math.log(d.low), math.log(d.high))))
            else:
                params[d.name] = float(rng.uniform(d.low, d.high))
        return number, params

    def report(self, trial: Any, step: int, value: float) -> bool:
        at = [c[step - 1] for c in self.curves if len(c) >= step]
        return step > _warmup(self.seeds) and len(at) >= 5 and value < float(np.median(at))

    def tell(self, trial: Any, outcome: dict | None) -> None:
        if outcome is not None and not outcome["pruned"]:
            per_seed = outcome["per_seed"]
            self.curves.append([self.score(per_seed[:i + 1]) for i in range(len(per_seed))])


def _searcher(dims: list[Dimension], start: dict[str, float], prior: list[dict], seed: int, seeds: int,
              score: Callable[[list[float]], float]) -> Any:
    try:
        import optuna  # noqa: F401
    except ImportError:
        return _RandomSearcher(dims, start, prior, seed, seeds, score)
    return _OptunaSearcher(dims, start, prior, seed, seeds, score)


# ------------------------------------------------------------------------------------------ the searches
def search_local(task: Task, dims: list[Dimension], start: dict[str, float], prior: list[dict], trials: int,
                 deadline: float, stop: Callable[[], bool], on_trial: Callable[[dict], None], seed: int = 0) -> str:
    """Trials one after another in this process until ``trials`` are done, the deadline passes or ``stop``.

    Returns:
        the searcher's name ("optuna-tpe" or "random").
    """
    searcher = _searcher(dims, start, prior, seed, task.seeds, task.score)
    done = len(prior)
    while done < trials and time.monotonic() < deadline and not stop():
        handle, params = searcher.ask()
        started = time.perf_counter()

        def report(per_seed: list[float], handle: Any = handle) -> bool:
            return stop() or searcher.report(handle, len(per_seed), task.score(per_seed))

        try:
            outcome = run_trial(task, params, report)
        except ValueError as exc:  # settings the learner refuses in combination: a failed trial, not the search
            searcher.tell(handle, None)
            print(f"gpc tune: a trial failed ({exc}); going on", file=sys.stderr)
            continue
        if stop() and outcome["pruned"]:  # cut short by Ctrl-C, not by the pruner: not a result
            break
        searcher.tell(handle, outcome)
        on_trial({"params": params, "state": "pruned" if outcome["pruned"] else "complete",
                  "objective": outcome["objective"], "per_seed": outcome["per_seed"],
                  "seconds": time.perf_counter() - started})
        done += 1
    return "optuna-tpe" if isinstance(searcher, _OptunaSearcher) else "random"


def _ray_trainable(config: dict, task_json: dict) -> None:
    """A Ray Tune trial: ``run_trial`` reporting the running objective after each seed (ASHA may stop it there)."""
    from ray import tune

    task = Task.from_json(task_json)

    def report(per_seed: list[float]) -> bool:
        tune.report({"objective": task.score(per_seed), "seeds_done": len(per_seed), "per_seed": per_seed})
        return False  # ASHA stops the trial itself

    run_trial(task, config, report)


_DRIVER: dict[str, dict] = {}
"""Per running Ray search, the driver's hooks (Tune pickles its callbacks, which must not hold them)."""


def _hooks(token: str) -> dict | None:
    """The hooks of the Ray search ``token`` (a module function, so that pickled callbacks refer to it by name)."""
    return _DRIVER.get(token)


def _record_callback(base: type, token: str) -> Any:
    """A Tune callback that passes each finished trial to the driver's ``on_trial`` (pruned or complete)."""

    class Record(base):
        def __init__(self, token: str) -> None:
            self.token = token

        def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            hooks = _hooks(self.token)
            if hooks is not None:
                hooks["started"][trial.trial_id] = time.perf_counter()

        def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            hooks = _hooks(self.token)
            result = trial.last_result or {}
            if hooks is None or "objective" not in result:
                return
            pruned = int(result.get("seeds_done", 0)) < hooks["seeds"]
            if pruned and hooks["stop"]():  # cut short by Ctrl-C, not by ASHA: not a result
                return
            began = hooks["started"].get(trial.trial_id, time.perf_counter())
            hooks["on_trial"]({"params": {k: float(v) for k, v in trial.config.items() if k in hooks["space"]},
                               "state": "pruned" if pruned else "complete", "objective": float(result["objective"]),
                               "per_seed": _floats(result.get("per_seed", [])),
                               "seconds": time.perf_counter() - began})

    return Record(token)


def _signal_stopper(base: type, token: str) -> Any:
    """A Tune stopper that ends the experiment when the driver's stop flag is set (Ctrl-C, SIGTERM)."""

    class StopOnSignal(base):
        def __init__(self, token: str) -> None:
            self.token = token

        def __call__(self, trial_id: str, result: dict) -> bool:
            return False

        def stop_all(self) -> bool:
            hooks = _hooks(self.token)
            return bool(hooks and hooks["stop"]())

    return StopOnSignal(token)


def search_ray(task: Task, dims: list[Dimension], start: dict[str, float], prior: list[dict], trials: int,
               budget: float | None, stop: Callable[[], bool], on_trial: Callable[[dict], None], jobs: int,
               address: str | None, out: Path, seed: int = 0) -> str:
    """The same search through Ray Tune: ``OptunaSearch`` (TPE) and ASHA, ``jobs`` trials at a time locally.

    Returns:
        the searcher's name.
    """
    require_ray()
    try:
        import optuna
        from ray import tune
        from ray.tune.callback import Callback
        from ray.tune.schedulers import ASHAScheduler
        from ray.tune.search.optuna import OptunaSearch
        from ray.tune.stopper import Stopper
    except ImportError as exc:
        raise CLIError(f"--backend ray needs Ray Tune and Optuna: pip install 'gpc[ray]' ({exc})") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    remaining = trials - len(prior)
    if remaining <= 0:
        return "optuna-tpe (ray tune)"
    space = {d.name: tune.choice(list(d.choices)) if d.choices else
             (tune.loguniform(d.low, d.high) if d.log else tune.uniform(d.low, d.high)) for d in dims}
    known = [r for r in prior if set(r["params"]) == set(space)]
    if known:
        searcher = OptunaSearch(metric="objective", mode="max", sampler=_tpe(optuna, seed + len(prior)),
                                points_to_evaluate=[r["params"] for r in known],
                                evaluated_rewards=[r["objective"] for r in known])
    else:
        searcher = OptunaSearch(metric="objective", mode="max", sampler=_tpe(optuna, seed + len(prior)),
                                points_to_evaluate=[start])
    scheduler = ASHAScheduler(time_attr="seeds_done", max_t=task.seeds, grace_period=_warmup(task.seeds) + 1,
                              reduction_factor=2)
    # Tune pickles its callbacks and stoppers with the experiment: they reach the driver's state by a token.
    token = f"{os.getpid()}-{time.monotonic_ns()}"
    _DRIVER[token] = {"on_trial": on_trial, "stop": stop, "space": set(space), "seeds": task.seeds, "started": {}}
    record, stopper = _record_callback(Callback, token), _signal_stopper(Stopper, token)
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"  # Ctrl-C is ours (StopFlag): keep what finished, exit 130
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    started_here = RayBackend(jobs, address).start()
    try:
        tuner = tune.Tuner(
            tune.with_parameters(_ray_trainable, task_json=task.as_json()),
            param_space=space,
            tune_config=tune.TuneConfig(metric="objective", mode="max", search_alg=searcher, scheduler=scheduler,
                                        num_samples=remaining, time_budget_s=budget,
                                        max_concurrent_trials=None if address else jobs, reuse_actors=True),
            run_config=tune.RunConfig(name=f"search-{len(prior)}", storage_path=str((out / "ray").resolve()), verbose=0,
                                      callbacks=[record], stop=stopper),
        )
        tuner.fit()
    finally:
        _DRIVER.pop(token, None)
        if started_here:
            require_ray().shutdown()
    return "optuna-tpe (ray tune)"


# ------------------------------------------------------------------------------------------ outputs
def read_trials(out: Path) -> list[dict]:
    """The finished trials stored in ``out/trials.jsonl`` (lines that do not parse are skipped)."""
    path = out / "trials.jsonl"
    if not path.is_file():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut short by a kill
        if isinstance(record, dict) and {"params", "state", "objective", "per_seed"} <= set(record):
            records.append(record)
    for i, record in enumerate(records):
        record["number"] = i
    return records


def _origin(task: Task) -> str:
    """Where a search starts, in words."""
    if not task.start:
        return task.base
    return f"a preset file ({task.base} with {plural(len(task.start), 'setting')} changed)"


def _clipped_start(task: Task) -> list[str]:
    """The starting point's values that lie outside their searched range ("threshold 3 → 0.95")."""
    return [f"{dim.name} {raw:.4g} → {dim.clip(raw):.4g}" for dim, raw in _space(task) if dim.clip(raw) != raw]


def _tied_noise(records: list[dict], start: dict[str, float]) -> list[dict]:
    """The trials, those stored before the policy's noise was searched given the ratio they ran at.

    Their noise followed the variance from the starting point's, so their ratio σ_n/√c_p is the start's.
    """
    if NOISE_RATIO in start:
        for record in records:
            record["params"].setdefault(NOISE_RATIO, start[NOISE_RATIO])
    return records


def best_trial(records: list[dict]) -> dict | None:
    """The finished (not pruned) trial with the highest objective."""
    complete = [r for r in records if r["state"] == "complete" and math.isfinite(r["objective"])]
    return max(complete, key=lambda r: r["objective"]) if complete else None


def _floats(per_seed: list) -> list:
    """Per-seed returns as plain floats (a seed's row of conditions as a list)."""
    return [[float(v) for v in x] if isinstance(x, list | tuple) else float(x) for x in per_seed]


def seed_range(seeds: int) -> str:
    """"seed 0" or "seeds 0–K−1": the training seeds of a trial."""
    return "seed 0" if seeds == 1 else f"seeds 0–{seeds - 1}"


def format_seeds(per_seed: list, sep: str = " ") -> str:
    """Per-seed returns in a line; a seed's returns under several conditions joined by "/"."""
    return sep.join("/".join(f"{v:.1f}" for v in x) if isinstance(x, list | tuple) else f"{x:.1f}"
                    for x in per_seed)


def write_table(path: Path, records: list[dict], dims: list[Dimension]) -> None:
    """``trials.csv``: one row per trial, its state, objective, per-seed returns and every searched value."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["trial", "state", "objective", "per_seed", "seconds", *[d.name for d in dims]])
        for r in records:
            writer.writerow([r["number"], r["state"], f"{r['objective']:.2f}",
                             format_seeds(r["per_seed"]), f"{r.get('seconds', 0.0):.1f}",
                             *[f"{r['params'].get(d.name, float('nan')):.6g}" for d in dims]])


def write_recording(path: Path, records: list[dict], dims: list[Dimension]) -> None:
    """``tune.rrd``: the objective per trial and the best so far (timeline ``trial``), each setting vs objective."""
    import rerun as rr

    rec = rr.RecordingStream("gpc-tune")
    best = -math.inf
    for r in records:
        rec.set_time("trial", sequence=r["number"])
        rec.log(f"objective/{r['state']}", rr.Scalars(r["objective"]))
        if r["state"] == "complete":
            best = max(best, r["objective"])
        if math.isfinite(best):
            rec.log("objective/best_so_far", rr.Scalars(best))
    for d in dims:
        points = [(math.log10(r["params"][d.name]) if d.log else r["params"][d.name], r["objective"])
                  for r in records if d.name in r["params"]]
        if points:
            label = ("log10_" if d.log else "") + d.name.replace("[", "_").replace("]", "")
            colors = [(80, 160, 255) if r["state"] == "complete" else (160, 160, 160) for r in records
                      if d.name in r["params"]]
            rec.log(f"settings/{label}", rr.Points2D(points, colors=colors, radii=0.5), static=True)
    rec.save(str(path))


def write_best(path: Path, task: Task, best: dict, searcher: str, total: int) -> Path:
    """``best.toml``: the best trial's settings as a preset file on top of the task's base variant."""
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in task.settings(best["params"]).items()}
    per_seed = format_seeds(best["per_seed"], ", ")
    what = ("smallest margin over the targets" if task.conditions else
            "lowest no-feedback return" if task.objective == "worst" else "mean no-feedback return")
    comments = [f"gpc tune {task.env} --learner {task.learner}: {task.describe()}, training {seed_range(task.seeds)}",
                f"best of {total} trials ({searcher}): trial {best['number']}, {what} "
                f"{best['objective']:.1f} (per seed: {per_seed})"]
    return preset_table.write_preset_file(
        path, preset_table.PresetFile(task.base, {(task.env, task.learner): settings}), comments)


# ------------------------------------------------------------------------------------------ the command
def condition(text: str) -> tuple[float, float, int, float]:
    """``--condition RATE,ERROR,EPISODES,TARGET``: one teacher and the return it should reach."""
    parts = text.split(",")
    try:
        if len(parts) != 4:
            raise ValueError
        rate, error, episodes, target = float(parts[0]), float(parts[1]), int(parts[2]), float(parts[3])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected RATE,ERROR,EPISODES,TARGET (e.g. 0.05,0.2,30,-300), got {text!r}") from None
    if not (0 <= rate <= 1 and 0 <= error <= 1) or episodes < 1 or not math.isfinite(target):
        raise argparse.ArgumentTypeError(
            f"expected rates in [0, 1], at least 1 episode and a finite target, got {text!r}")
    return rate, error, episodes, target


def add_tune(sub: Any) -> None:
    """The ``tune`` subcommand's arguments."""
    p = sub.add_parser("tune", help="search a learner's settings for a task with a simulated teacher",
                       description="Search a learner's settings: each trial teaches --seeds seeded sessions with "
                                   "the oracle and scores the mean no-feedback evaluation return; the best settings "
                                   "are written as a preset file.")
    p.add_argument("env", help="the environment (one with a reference controller: see gpc envs)")
    p.add_argument("--learner", default="gpc", choices=tuple(TUNED), help="which learner (default gpc)")
    p.add_argument("--feedback-rate", type=probability, default=None, help="γ of the oracle (default 0.05)")
    p.add_argument("--error-rate", type=probability, default=None, help="e, erroneous feedback (default 0)")
    p.add_argument("--condition", dest="conditions", type=condition, action="append", default=None,
                   metavar="RATE,ERROR,EPISODES,TARGET",
                   help="tune for several teachers at once (repeat it; instead of --feedback-rate, --error-rate "
                        "and --episodes): a trial teaches each on every seed and scores the smallest margin of "
                        "its return over the target, so that ≥ 0 meets them all; e.g. --condition 0.2,0,20,-150 "
                        "--condition 0.05,0.2,30,-300")
    p.add_argument("--episodes", type=positive, default=None,
                   help="episodes per session (default: "
                        + ", ".join(f"{name} {task.tune_episodes}" for name, task in TASKS.items()) + ", else 30)")
    p.add_argument("--seeds", type=positive, default=3, help="training sessions per trial, seeds 0…K−1 (default 3)")
    p.add_argument("--objective", choices=("mean", "worst"), default="mean",
                   help="what a trial scores: the mean evaluation return over the seeds (default), or the worst "
                        "seed's (for a target every seed must meet)")
    p.add_argument("--eval-episodes", type=positive, default=5,
                   help="no-feedback evaluation episodes per session, on held-out seeds (default 5)")
    p.add_argument("--trials", type=positive, default=60, help="trials in all, counting those already in --out "
                                                            "(default 60)")
    p.add_argument("--time-budget", type=float, default=None, metavar="SECONDS",
                   help="stop starting trials after this long (default: none)")
    p.add_argument("--from", dest="start", default="tuned", metavar="paper|tuned|FILE",
                   help="the starting point: the tuned preset (default), Table II's (paper), or a preset file")
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local: one trial at a time in this process (default); ray: Ray Tune, several at once")
    p.add_argument("--address", default=None, help="with --backend ray: the cluster (auto or ray://HOST:PORT)")
    p.add_argument("--jobs", type=positive, default=None, help="with a local Ray: its CPUs (default: the cores)")
    p.add_argument("--search-seed", type=int, default=0, help="seeds the sampler (default 0)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default recordings/tune-ENV-<time>/); a folder with trials resumes")


def _task(args: argparse.Namespace) -> Task:
    from gpc.envs import UnknownEnvironment, UnsupportedEnvironment, resolve
    from teachers.references import REFERENCES

    try:
        spec = resolve(args.env)
    except (UnknownEnvironment, UnsupportedEnvironment) as exc:
        raise CLIError(str(exc)) from None
    env = getattr(spec, "name", args.env)
    if env not in REFERENCES:
        raise CLIError(f"tuning needs the oracle's reference controller and {env} has none "
                       f"(have: {', '.join(REFERENCES)})")
    if args.time_budget is not None and not (math.isfinite(args.time_budget) and args.time_budget > 0):
        raise CLIError(f"--time-budget must be a positive number of seconds, got {args.time_budget}")
    if args.address and args.backend != "ray":
        raise CLIError("--address needs --backend ray")
    conditions = [list(c) for c in args.conditions or []]
    if conditions and (args.feedback_rate is not None or args.error_rate is not None or args.episodes is not None):
        raise CLIError("--condition gives each teacher's rate, error rate and episodes: leave out --feedback-rate, "
                       "--error-rate and --episodes")
    if conditions:
        rate, error, episodes = conditions[0][0], conditions[0][1], int(conditions[0][2])
    else:
        rate = 0.05 if args.feedback_rate is None else args.feedback_rate
        error = 0.0 if args.error_rate is None else args.error_rate
        episodes = args.episodes or (TASKS[env].tune_episodes if env in TASKS else 30)
    base, start = "tuned", {}
    if args.start in preset_table.VARIANTS:
        base = args.start
    else:
        try:
            presets = preset_table.load_preset_file(args.start)
        except preset_table.PresetFileError as exc:
            raise CLIError(f"--from takes paper, tuned or a preset file: {exc}") from None
        if presets.settings and (env, args.learner) not in presets.settings:  # as gpc teach --preset refuses it
            has = ", ".join(f"{e} {learner}" for e, learner in sorted(presets.settings))
            raise CLIError(f"--from {args.start} has settings for {has}, not for {env} {args.learner}: start from a "
                           f"preset file for {env} (or --from tuned|paper)")
        base, start = presets.base, presets.overrides(env, args.learner)
    task = Task(env, args.learner, rate, error, episodes, args.seeds, args.eval_episodes, base, start, args.objective,
                conditions)
    try:
        task.start_config  # noqa: B018 - builds the learner once: a setting it refuses is exit 2 here
    except ValueError as exc:
        raise CLIError(str(exc).splitlines()[0]) from None
    return task


def cmd_tune(args: argparse.Namespace) -> int:
    """``gpc tune``."""
    task = _task(args)
    if args.backend == "ray":
        require_ray()
    out = args.out or Path("recordings") / f"tune-{task.env}-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        stored = out / "tune.json"
        if stored.is_file():
            try:
                previous = Task.from_json(json.loads(stored.read_text()))
            except (json.JSONDecodeError, TypeError) as exc:
                raise CLIError(f"{stored} is not a task this command wrote ({exc}); use another --out") from None
            if not previous.same_search(task):
                def what(t: Task) -> str:
                    return (f"{t.env} {t.learner}, {t.describe()}, {t.seeds} seeds, {t.eval_episodes} evaluation "
                            f"episodes, objective {t.objective}")

                raise CLIError(f"{out} holds a search of another task ({what(previous)}; asked: {what(task)}); "
                               f"use another --out")
            if (previous.base, previous.start) != (task.base, task.start):
                print(f"gpc tune: {out} resumes its search from where it started, {_origin(previous)}; --from "
                      f"{args.start} applies to a new --out", file=sys.stderr)
            task = Task(**{**task.as_json(), "base": previous.base, "start": previous.start})
        else:
            stored.write_text(json.dumps(task.as_json(), indent=1))
        log = (out / "trials.jsonl").open("a")
    except OSError as exc:
        raise CLIError(f"cannot write to {out}: {exc.strerror or exc}") from None
    dims, start = search_space(task)
    clipped = _clipped_start(task)
    if clipped:
        print(f"gpc tune: the starting point lies outside the searched range in {', '.join(clipped)}: the first "
              "trial starts at the nearest value inside it", file=sys.stderr)
    prior = _tied_noise(read_trials(out), start)
    records = list(prior)
    best = best_trial(records)
    began = time.perf_counter()
    jobs = args.jobs or os.cpu_count() or 1
    done = (f"{len(prior)} of {args.trials} trials already in {out}" if len(prior) <= args.trials else
            f"{len(prior)} trials already in {out}, more than --trials {args.trials}: none to run")
    print(f"gpc tune: {task.env} {task.learner}, {task.describe()}; {plural(task.seeds, 'seed')} per trial,"
          f" {len(dims)} settings, from {_origin(task)}; {done}", file=sys.stderr)

    def on_trial(record: dict) -> None:
        nonlocal best
        record["number"] = len(records)
        log.write(json.dumps(record) + "\n")
        log.flush()
        os.fsync(log.fileno())
        records.append(record)
        if record["state"] == "complete" and (best is None or record["objective"] > best["objective"]):
            best = record
        what = "complete" if record["state"] == "complete" else f"pruned after {len(record['per_seed'])} seed(s)"
        best_text = f"best {best['objective']:8.1f} (#{best['number']})" if best else "best –"
        # Trials are numbered from 0, as in trials.csv and best.toml; "k of N" counts them.
        print(f"  trial #{record['number']:<3d} ({record['number'] + 1:3d} of {args.trials}) {what:22s} "
              f"objective {record['objective']:8.1f}  "
              f"{best_text}  ({record.get('seconds', 0.0):.1f} s, {time.perf_counter() - began:5.0f} s so far)",
              file=sys.stderr)

    interrupted = False
    searcher = "optuna-tpe"
    try:
        with StopFlag() as stop:
            if args.backend == "ray":
                searcher = search_ray(task, dims, start, prior, args.trials, args.time_budget, stop, on_trial, jobs,
                                      args.address, out, args.search_seed)
            else:
                deadline = time.monotonic() + (args.time_budget if args.time_budget else math.inf)
                searcher = search_local(task, dims, start, prior, args.trials, deadline, stop, on_trial,
                                        args.search_seed)
        interrupted = stop.signal is not None
    except KeyboardInterrupt:
        interrupted = True
    finally:
        log.close()
    if interrupted:
        print("gpc tune: interrupted; finished trials are kept and the next call with this --out resumes",
              file=sys.stderr)
    records = _tied_noise(read_trials(out), start)
    best = best_trial(records)
    write_table(out / "trials.csv", records, dims)
    write_recording(out / "tune.rrd", records, dims)
    outputs = [out / "trials.csv", out / "tune.rrd"]
    if best is not None:
        outputs.insert(0, write_best(out / "best.toml", task, best, searcher, len(records)))
        print(f"best: trial {best['number']}, objective {best['objective']:.1f} "
              f"(per seed {format_seeds(best['per_seed'], ', ')})")
        for name, value in sorted(task.settings(best["params"]).items()):
            print(f"  {name} = {value}")
    else:
        print("no trial finished", file=sys.stderr)
    pruned = sum(r["state"] == "pruned" for r in records)
    print(f"wrote {', '.join(str(p) for p in outputs)} ({len(records)} trials, {pruned} pruned, "
          f"{(time.perf_counter() - began) / 60:.1f} min)", file=sys.stderr)
    return EXIT_INTERRUPTED if interrupted else 0
