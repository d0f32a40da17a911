"""``gpc tune ENV``: the command line of the search, its folder (resumed when it holds trials) and its report."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from gpc import presets as preset_table
from gpc.app.backends import BACKENDS, require_ray
from gpc.app.common import EXIT_INTERRUPTED, CLIError, StopFlag, plural, positive, probability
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

__all__ = ["add_tune", "cmd_tune", "condition"]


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
                print(f"gpc tune: {out} resumes its search from where it started, {origin(previous)}; --from "
                      f"{args.start} applies to a new --out", file=sys.stderr)
            task = Task(**{**task.as_json(), "base": previous.base, "start": previous.start})
        else:
            stored.write_text(json.dumps(task.as_json(), indent=1))
        log = (out / "trials.jsonl").open("a")
    except OSError as exc:
        raise CLIError(f"cannot write to {out}: {exc.strerror or exc}") from None
    dims, start = search_space(task)
    clipped = clipped_start(task)
    if clipped:
        print(f"gpc tune: the starting point lies outside the searched range in {', '.join(clipped)}: the first "
              "trial starts at the nearest value inside it", file=sys.stderr)
    prior = tied_noise(read_trials(out), start)
    records = list(prior)
    best = best_trial(records)
    began = time.perf_counter()
    jobs = args.jobs or os.cpu_count() or 1
    done = (f"{len(prior)} of {args.trials} trials already in {out}" if len(prior) <= args.trials else
            f"{len(prior)} trials already in {out}, more than --trials {args.trials}: none to run")
    print(f"gpc tune: {task.env} {task.learner}, {task.describe()}; {plural(task.seeds, 'seed')} per trial,"
          f" {len(dims)} settings, from {origin(task)}; {done}", file=sys.stderr)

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
    records = tied_noise(read_trials(out), start)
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
