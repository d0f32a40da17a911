"""``gpc reproduce``: the paper's studies with simulated teachers, run in parallel, with verdicts on its claims.

The runs come from ``sweep``, the tables from ``report``, the verdicts and their statistics from ``claims``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

from gpc.app import experiments as ex
from gpc.app.backends import BACKENDS, make_backend
from gpc.app.common import EXIT_INTERRUPTED, CLIError, StopFlag, count, plural
from gpc.envs import TASKS
from gpc.presets import PresetFileError, load_preset_file

__all__ = ["add_reproduce", "cmd_reproduce"]


def add_reproduce(sub: Any) -> None:
    """The ``reproduce`` subcommand's arguments."""
    parser = sub.add_parser("reproduce", help="run the paper's studies",
                         description="Run the paper's studies with simulated teachers and summarise them.")
    parser.add_argument("study", choices=("robustness", "learning-rate", "active-learning", "all", "teachers"),
                     help="robustness (GPC, GPC-NS, COACH × error rates), learning-rate, active-learning (Table I), "
                          "all (the paper's three), or teachers (ours: GPC with and without credit assignment, "
                          "GPC-NS and COACH under teachers that err like people, see docs/teachers.md)")
    parser.add_argument("--seeds", type=count, default=10,
                        help="training seeds per cell (default 10; the claim tests need at least 3)")
    parser.add_argument("--episodes", type=count, default=None,
                     help="episodes per run (default: "
                          + ", ".join(f"{name} {task.episodes}" for name, task in TASKS.items()) + ")")
    parser.add_argument("--envs", default="pendulum,cartpole,lunarlander",
                     help="comma-separated environments for the robustness and teachers studies (default: all three)")
    parser.add_argument("--teacher-models", dest="teacher_models", default=None, metavar="NAMES",
                        help="with teachers: the teacher models to run, comma-separated, of "
                             f"{', '.join(ex.TEACHER_CASES)} (default: all)")
    parser.add_argument("--jobs", type=count, default=None, help="parallel processes (default: the cores there are)")
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="local: a process pool on this machine (the default); ray: Ray tasks, on a local Ray or "
                             "on the cluster at --address (needs pip install 'gpc[ray]')")
    parser.add_argument("--address", default=None,
                        help="with --backend ray: the cluster to join (auto, or ray://HOST:PORT); default: start a "
                             "local Ray with --jobs CPUs")
    parser.add_argument("--preset", type=Path, default=None, metavar="FILE",
                        help="a preset file (TOML, as gpc tune writes it): its settings for the envs and learners it "
                             "names, on top of its base variant")
    parser.add_argument("--out", type=Path, default=None,
                     help="output folder (default recordings/reproduce-<time>/); finished runs there are not rerun")


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``gpc reproduce``."""
    envs = tuple(e.strip() for e in args.envs.split(",") if e.strip())
    unknown = [e for e in envs if e not in ex.ENVS]
    if unknown or not envs:
        raise CLIError(f"--envs takes a comma-separated list of {', '.join(ex.ENVS)}; got {args.envs!r}")
    if args.seeds < 1 or (args.episodes is not None and args.episodes < 1):
        raise CLIError("--seeds and --episodes must be at least 1")
    studies = ex.STUDIES if args.study == "all" else (args.study,)
    chosen = None
    if args.teacher_models is not None:
        if args.study != "teachers":
            raise CLIError("--teacher-models is an option of the teachers study (gpc reproduce teachers)")
        chosen = [m.strip() for m in args.teacher_models.split(",") if m.strip()]
        unknown = [m for m in chosen if m not in ex.TEACHER_CASES]
        if unknown or not chosen:
            raise CLIError(f"--teacher-models takes a comma-separated list of {', '.join(ex.TEACHER_CASES)}; got "
                           f"{args.teacher_models!r}")
    jobs = args.jobs or os.cpu_count() or 1
    backend = make_backend(args.backend, jobs, args.address)  # before any output: a missing Ray is exit 2
    presets = None
    if args.preset is not None:
        try:
            presets = load_preset_file(args.preset)
        except PresetFileError as exc:
            raise CLIError(str(exc)) from None
    out = args.out or Path("recordings") / f"reproduce-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    runs = [run for study in studies for run in ex.plan(study, args.seeds, args.episodes, envs)]
    if chosen is not None:
        runs = [r for r in runs if r.case.removesuffix(ex.CREDIT) in chosen]
    if presets is not None:
        runs = ex.with_preset(runs, presets)
    started = time.perf_counter()
    where = backend.describe()

    def progress(done: int, total: int, result: dict | None) -> None:
        if result is None:
            print(f"gpc reproduce: {total} runs, {done} already done in {out}, on {where}", file=sys.stderr)
            return
        run = result["run"]
        case = f" ({run['case']})" if run["case"] else ""
        print(f"  [{done:4d}/{total}] {run['study']} {run['env']} {run['learner']}{case} e={run['error_rate']:g} "
              f"γ={run['feedback_rate']:.3g} seed {run['seed']}: final return {result['eval_return']:8.1f}  "
              f"({result['seconds']:.1f} s, {time.perf_counter() - started:6.0f} s so far)", file=sys.stderr)

    interrupted = False
    results: dict = {}
    try:
        # SIGINT/SIGTERM: let the running sessions finish, keep them, write what there is, exit 130.
        with StopFlag() as stop:
            def notice(text: str) -> None:
                print(f"gpc reproduce: {text}", file=sys.stderr)

            results = ex.run_sweep(runs, out, jobs, progress, stop=stop, backend=backend, notice=notice)
            if "active-learning" in studies and not stop():
                follow = ex.follow_up(runs, results)
                if presets is not None:
                    follow = ex.with_preset(follow, presets)
                results.update(ex.run_sweep(follow, out, jobs, progress, stop=stop, backend=backend, notice=notice))
        if stop.signal is not None:
            raise KeyboardInterrupt
    except (KeyboardInterrupt, ex.SweepError) as exc:
        interrupted = True
        reason = "interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)
        print(f"gpc reproduce: {reason}; finished runs are kept and the next call resumes", file=sys.stderr)
        results = ex.load_results(out)
    seconds = time.perf_counter() - started
    cells = ex.write_outputs(out, results, seconds)
    from viz.curves import write_curves

    write_curves(out / "curves.rrd", cells)
    print(_for_terminal((out / "summary.md").read_text()))
    print(f"wrote {out / 'episodes.csv'}, {out / 'summary.md'}, {out / 'summary.json'} and {out / 'curves.rrd'} "
          f"({seconds / 60:.1f} min)",
          file=sys.stderr)
    return EXIT_INTERRUPTED if interrupted else 0


def _for_terminal(summary: str) -> str:
    """The summary without the claims a partial run cannot judge (one line says how many; the file keeps them)."""
    lines = summary.splitlines()
    absent = [line for line in lines if "**not evaluated** (not in this run" in line]
    if not absent:
        return summary
    kept = [line for line in lines if line not in absent]
    return "\n".join([*kept, "", f"{plural(len(absent), 'claim')} not evaluated: this run has none of their cells "
                                 f"(summary.md lists them)."])
