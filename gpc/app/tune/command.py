"""``gpc tune ENV``: the command line of the search, its folder (resumed when it holds trials) and its report."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from gpc import presets as preset_table
from gpc.app.backends import BACKENDS, check_address, require_ray
from gpc.app.common import EXIT_INTERRUPTED, CLIError, StopFlag, plural, positive, probability
from gpc.app.options import OptionGroup, OrNone, option
from gpc.app.outputs import Outputs, write_file, writing
from gpc.app.tune.outputs import (
    best_trial,
    clipped_start,
    format_seeds,
    origin,
    read_trials,
    tied_noise,
    write_best,
    write_recording,
    write_table,
)
from gpc.app.tune.ray import search_ray
from gpc.app.tune.searchers import search_local
from gpc.app.tune.space import TUNED, Task, search_space
from gpc.envs import TASKS
from gpc.settings import Real

__all__ = ["TuneOptions", "add_tune", "cmd_tune", "condition", "task_of"]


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


def _seed32(text: str) -> int:
    """A seed the samplers take: a whole number from 0 to 2³²−1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number from 0 to 4294967295, got {text!r}") from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"expected a whole number from 0 to 4294967295, got {value}")
    return value


@dataclass(frozen=True)
class TuneOptions(OptionGroup):
    """What ``gpc tune`` searches, for how long, on which backend, and where it keeps the trials."""

    env: str = option("", "the environment (one with a reference controller: see gpc envs)", positional=True,
                      metavar="ENV")
    learner: str = option("gpc", "which learner (default gpc)", choices=tuple(TUNED))
    feedback_rate: float | None = option(None, "γ of the oracle (default 0.05)", type=probability)
    error_rate: float | None = option(None, "e, erroneous feedback (default 0)", type=probability)
    conditions: tuple[tuple[float, float, int, float], ...] = option(
        (), "tune for several teachers at once (repeat it; instead of --feedback-rate, --error-rate and "
            "--episodes): a trial teaches each on every seed and scores the smallest margin of its return over the "
            "target, so that ≥ 0 meets them all; e.g. --condition 0.2,0,20,-150 --condition 0.05,0.2,30,-300",
        flag="--condition", type=condition, action="append", metavar="RATE,ERROR,EPISODES,TARGET")
    episodes: int | None = option(
        None, "episodes per session (default: "
              + ", ".join(f"{name} {task.tune_episodes}" for name, task in TASKS.items()) + ", else 30)",
        type=positive)
    seeds: int = option(3, "training sessions per trial, seeds 0…K−1 (default 3)", type=positive)
    objective: str = option("mean", "what a trial scores: the mean evaluation return over the seeds (default), or "
                                    "the worst seed's (for a target every seed must meet)", choices=("mean", "worst"))
    eval_episodes: int = option(5, "no-feedback evaluation episodes per session, on held-out seeds (default 5)",
                                type=positive)
    trials: int = option(60, "trials in all, counting those already in --out (default 60)", type=positive)
    time_budget: float | None = option(None, "stop starting trials after this long (default: none)", type=float,
                                       metavar="SECONDS", constraint=OrNone(Real(0.0, None, low_open=True)),
                                       message="{flag} must be a positive number of seconds, got {value}")
    start: str = option("tuned", "the starting point: the tuned preset (default), Table II's (paper), or a preset "
                                 "file", flag="--from", metavar="paper|tuned|FILE")
    backend: str = option("local", "local: one trial at a time in this process (default); ray: Ray Tune, several "
                                   "at once", choices=BACKENDS)
    address: str | None = option(None, "with --backend ray: the cluster (auto or ray://HOST:PORT)")
    jobs: int | None = option(None, "with a local Ray: its CPUs (default: the cores)", type=positive)
    search_seed: int = option(0, "seeds the sampler, from 0 to 2³²−1 (default 0)", type=_seed32, metavar="SEED")
    out: Path | None = option(None, "output folder (default recordings/tune-ENV-<time>/); a folder with trials "
                                    "resumes", type=Path)

    def check(self) -> None:
        """``--address`` is a Ray cluster's; ``--condition`` gives what the single teacher's flags would."""
        if self.address and self.backend != "ray":
            raise CLIError("--address needs --backend ray")
        if self.conditions and (self.feedback_rate is not None or self.error_rate is not None
                                or self.episodes is not None):
            raise CLIError("--condition gives each teacher's rate, error rate and episodes: leave out "
                           "--feedback-rate, --error-rate and --episodes")


def add_tune(sub: Any) -> None:
    """The ``tune`` subcommand's arguments."""
    p = sub.add_parser("tune", help="search a learner's settings for a task with a simulated teacher",
                       description="Search a learner's settings: each trial teaches --seeds seeded sessions with "
                                   "the oracle and scores the mean no-feedback evaluation return; the best settings "
                                   "are written as a preset file.")
    TuneOptions.add_to(p)


def task_of(options: TuneOptions) -> Task:
    """The task a search optimises, from its options.

    A ``CLIError`` for an env without a reference controller, a starting point that cannot be read, or settings
    the learner refuses.
    """
    from gpc.envs import UnknownEnvironment, UnsupportedEnvironment, resolve
    from teachers.references import REFERENCES

    try:
        env = resolve(options.env).name
    except (UnknownEnvironment, UnsupportedEnvironment) as exc:
        raise CLIError(str(exc)) from None
    if env not in REFERENCES:
        raise CLIError(f"tuning needs the oracle's reference controller and {env} has none "
                       f"(have: {', '.join(REFERENCES)})")
    conditions = [list(c) for c in options.conditions]
    if conditions:
        rate, error, episodes = conditions[0][0], conditions[0][1], int(conditions[0][2])
    else:
        rate = 0.05 if options.feedback_rate is None else options.feedback_rate
        error = 0.0 if options.error_rate is None else options.error_rate
        episodes = options.episodes or (TASKS[env].tune_episodes if env in TASKS else 30)
    base, start = _start(options, env)
    task = Task(env, options.learner, rate, error, episodes, options.seeds, options.eval_episodes, base, start,
                options.objective, conditions)
    try:
        task.start_config  # noqa: B018 - builds the learner once: a setting it refuses is exit 2 here
    except ValueError as exc:
        raise CLIError(str(exc).splitlines()[0]) from None
    return task


def _start(options: TuneOptions, env: str) -> tuple[str, dict]:
    """Where the search starts: a built-in variant, or a preset file's base and its settings for the task."""
    if options.start in preset_table.VARIANTS:
        return options.start, {}
    try:
        presets = preset_table.load_preset_file(options.start)
    except preset_table.PresetFileError as exc:
        raise CLIError(f"--from takes paper, tuned or a preset file: {exc}") from None
    if presets.settings and (env, options.learner) not in presets.settings:  # as gpc teach --preset refuses it
        has = ", ".join(f"{e} {learner}" for e, learner in sorted(presets.settings))
        raise CLIError(f"--from {options.start} has settings for {has}, not for {env} {options.learner}: start from "
                       f"a preset file for {env} (or --from tuned|paper)")
    return presets.base, presets.overrides(env, options.learner)


def _resume(task: Task, out: Path, options: TuneOptions) -> Task:
    """The task of the folder ``out``.

    A new folder gets ``tune.json``; one that holds a search resumes it from where it started, and refuses
    another task.
    """
    stored = out / "tune.json"
    if not stored.is_file():
        write_file(stored, json.dumps(task.as_json(), indent=1), "the search's task")
        return task
    try:
        previous = Task.from_json(json.loads(stored.read_text(encoding="utf-8")))
    except (ValueError, TypeError, AttributeError, KeyError) as exc:  # not UTF-8, not JSON, not a task
        raise CLIError(f"{stored} is not a task this command wrote ({str(exc).splitlines()[0]}); restore it, or "
                       "use another --out") from None
    if not previous.same_search(task):
        def what(t: Task) -> str:
            return (f"{t.env} {t.learner}, {t.describe()}, {t.seeds} seeds, {t.eval_episodes} evaluation "
                    f"episodes, objective {t.objective}")

        raise CLIError(f"{out} holds a search of another task ({what(previous)}; asked: {what(task)}); use another "
                       f"--out")
    if (previous.base, previous.start) != (task.base, task.start):
        print(f"gpc tune: {out} resumes its search from where it started, {origin(previous)}; --from "
              f"{options.start} applies to a new --out", file=sys.stderr)
    return Task(**{**task.as_json(), "base": previous.base, "start": previous.start})


TRIAL_BYTES = 20_000
"""Room one trial may take: its line in trials.jsonl and trials.csv and its points in tune.rrd."""

OUTPUT_BYTES = 5_000_000
"""Room for the files written from the trials (tune.rrd, best.toml, trials.csv) besides the trials' own."""


def cmd_tune(args: argparse.Namespace) -> int:
    """``gpc tune``: the task, its folder (resumed), the search under its stop flag, then the outputs."""
    options = TuneOptions.from_args(args)
    task = task_of(options)
    if options.backend == "ray":
        require_ray()
        check_address(options.address)
    out = options.out or Path("recordings") / f"tune-{task.env}-{time.strftime('%Y%m%d-%H%M%S')}"
    with contextlib.ExitStack() as stack:
        # Checked and locked before anything is written: two searches in one folder would number trials twice.
        stack.enter_context(Outputs()).folder(out, "the search's folder", need_bytes=TRIAL_BYTES * options.trials
                                              + OUTPUT_BYTES, file_bytes=OUTPUT_BYTES)
        task = _resume(task, out, options)
        with writing(out / "trials.jsonl", "the trials"):
            log = stack.enter_context((out / "trials.jsonl").open("a", encoding="utf-8"))
        dims, start = search_space(task)
        clipped = clipped_start(task)
        if clipped:
            print(f"gpc tune: the starting point lies outside the searched range in {', '.join(clipped)}: the "
                  "first trial starts at the nearest value inside it", file=sys.stderr)
        began = time.perf_counter()
        interrupted, searcher = _search(task, options, out, log, dims, start, began)
    if interrupted:
        print("gpc tune: interrupted; finished trials are kept and the next call with this --out resumes",
              file=sys.stderr)
    _outputs(task, out, dims, start, searcher, began)
    return EXIT_INTERRUPTED if interrupted else 0


def _search(task: Task, options: TuneOptions, out: Path, log: IO[str], dims: list, start: dict,
            began: float) -> tuple[bool, str]:
    """The trials still to run, each stored as it finishes; (whether a signal cut it short, the searcher)."""
    prior = tied_noise(read_trials(out), start)
    records = list(prior)
    best = best_trial(records)
    done = (f"{len(prior)} of {options.trials} trials already in {out}" if len(prior) <= options.trials else
            f"{len(prior)} trials already in {out}, more than --trials {options.trials}: none to run")
    print(f"gpc tune: {task.env} {task.learner}, {task.describe()}; {plural(task.seeds, 'seed')} per trial,"
          f" {len(dims)} settings, from {origin(task)}; {done}", file=sys.stderr)

    def on_trial(record: dict) -> None:
        nonlocal best
        record["number"] = len(records)
        with writing(out / "trials.jsonl", "the trials"):  # a full disk: one line; the trials before it stay
            log.write(json.dumps(record) + "\n")
            log.flush()
            os.fsync(log.fileno())
        records.append(record)
        if record["state"] == "complete" and (best is None or record["objective"] > best["objective"]):
            best = record
        what = "complete" if record["state"] == "complete" else f"pruned after {len(record['per_seed'])} seed(s)"
        best_text = f"best {best['objective']:8.1f} (#{best['number']})" if best else "best –"
        # Trials are numbered from 0, as in trials.csv and best.toml; "k of N" counts them.
        print(f"  trial #{record['number']:<3d} ({record['number'] + 1:3d} of {options.trials}) {what:22s} "
              f"objective {record['objective']:8.1f}  "
              f"{best_text}  ({record.get('seconds', 0.0):.1f} s, {time.perf_counter() - began:5.0f} s so far)",
              file=sys.stderr)

    searcher = "optuna-tpe"
    try:
        with StopFlag() as stop:
            if options.backend == "ray":
                searcher = search_ray(task, dims, start, prior, options.trials, options.time_budget, stop, on_trial,
                                      options.jobs or os.cpu_count() or 1, options.address, out,
                                      options.search_seed)
            else:
                deadline = time.monotonic() + (options.time_budget if options.time_budget else math.inf)
                searcher = search_local(task, dims, start, prior, options.trials, deadline, stop, on_trial,
                                        options.search_seed)
        return stop.signal is not None, searcher
    except KeyboardInterrupt:
        return True, searcher


def _outputs(task: Task, out: Path, dims: list, start: dict, searcher: str, began: float) -> None:
    """``trials.csv``, ``tune.rrd`` and ``best.toml`` from every trial in the folder, and the best in words."""
    records = tied_noise(read_trials(out), start)
    best = best_trial(records)
    write_table(out / "trials.csv", records, dims)
    with writing(out / "tune.rrd", "the trials' recording"):
        write_recording(out / "tune.rrd", records, dims)
    outputs = [out / "trials.csv", out / "tune.rrd"]
    if best is not None:
        with writing(out / "best.toml", "the best settings"):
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
