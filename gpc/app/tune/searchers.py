"""One trial, and the searchers that choose the next: Optuna's TPE with a median pruner, or a seeded random search.

``run_trial`` teaches and evaluates a task's training seeds with one set of settings; ``search_local`` runs
trials one after another in this process, with Optuna's TPE when it is installed and a seeded random search with
the same median stopping rule when it is not.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from gpc.app.tune.space import EVAL_SEED, Dimension, Task

__all__ = ["run_trial", "search_local", "tpe", "warmup"]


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


def warmup(seeds: int) -> int:
    """Seeds a trial runs before it may be stopped: one seed alone says little, unless a trial has only two."""
    return 1 if seeds > 2 else 0


def tpe(optuna: Any, seed: int) -> Any:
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
            direction="maximize", sampler=tpe(optuna, seed + len(prior)),
            pruner=optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=warmup(seeds)))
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
        return step > warmup(self.seeds) and len(at) >= 5 and value < float(np.median(at))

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
