"""The search on Ray Tune: Optuna's TPE through ``OptunaSearch`` and ASHA, several trials at once.

Tune pickles its callbacks and stoppers with the experiment, so they reach the driver's state (its ``on_trial``
and stop flag) by a token, through this module's ``_DRIVER``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gpc.app.backends import RayBackend, require_ray
from gpc.app.common import CLIError
from gpc.app.tune.outputs import floats
from gpc.app.tune.searchers import run_trial, tpe, warmup
from gpc.app.tune.space import Dimension, Task

__all__ = ["search_ray"]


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
                               "per_seed": floats(result.get("per_seed", [])),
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
        searcher = OptunaSearch(metric="objective", mode="max", sampler=tpe(optuna, seed + len(prior)),
                                points_to_evaluate=[r["params"] for r in known],
                                evaluated_rewards=[r["objective"] for r in known])
    else:
        searcher = OptunaSearch(metric="objective", mode="max", sampler=tpe(optuna, seed + len(prior)),
                                points_to_evaluate=[start])
    scheduler = ASHAScheduler(time_attr="seeds_done", max_t=task.seeds, grace_period=warmup(task.seeds) + 1,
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
