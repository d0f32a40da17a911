"""``gpc reproduce``: the paper's studies with simulated teachers, run in parallel, with verdicts on its claims.

The runs come from ``sweep``, the tables from ``report``, the verdicts and their statistics from ``claims``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gpc.app import experiments as ex
from gpc.app.backends import BACKENDS, make_backend
from gpc.app.common import EXIT_INTERRUPTED, CLIError, StopFlag, count, plural, positive
from gpc.app.options import OptionGroup, option
from gpc.app.outputs import Outputs, writing
from gpc.envs import TASKS
from gpc.presets import PresetFileError, load_preset_file

__all__ = ["ReproduceOptions", "add_reproduce", "cmd_reproduce", "planned_runs"]


@dataclass(frozen=True)
class ReproduceOptions(OptionGroup):
    """Which studies, on how many seeds and episodes, where they run and where they are kept."""

    study: str = option("all", "robustness (GPC, GPC-NS, COACH × error rates), learning-rate, active-learning (Table "
                               "I), all (the paper's three), or teachers (ours: GPC with and without credit "
                               "assignment, GPC-NS and COACH under teachers that err like people, see "
                               "docs/teachers.md)", positional=True,
                        choices=("robustness", "learning-rate", "active-learning", "all", "teachers"))
    seeds: int = option(10, "training seeds per cell (default 10; the claim tests need at least 3)", type=count)
    episodes: int | None = option(None, "episodes per run (default: " + ", ".join(
        f"{name} {task.episodes}" for name, task in TASKS.items()) + ")", type=count)
    total_steps: int | None = option(None, "with teachers: a budget of steps per run instead of episodes (ten "
                                           "minutes of a person at 15 steps per second are 9000)", type=count,
                                     metavar="N")
    envs: str = option(",".join(ex.ENVS), "comma-separated environments for the robustness and teachers studies "
                                          "(default: all three)")
    feedback_rates: str = option(",".join(f"{g:g}" for g in ex.FEEDBACK_RATES),
                                 "comma-separated feedback rates γ of the robustness study (default: the paper's "
                                 "0.05; 0.05,0.2 adds γ = 20 %%, which no claim reads)", metavar="RATES")
    teacher_models: str | None = option(None, "with teachers: the teacher models to run, comma-separated, of "
                                              f"{', '.join(ex.TEACHER_CASES)} (default: all)", metavar="NAMES")
    jobs: int | None = option(None, "parallel processes, at least 1 (default: the cores there are)", type=positive)
    backend: str = option("local", "local: a process pool on this machine (the default); ray: Ray tasks, on a local "
                                   "Ray or on the cluster at --address (needs pip install 'gpc[ray]')",
                          choices=BACKENDS)
    address: str | None = option(None, "with --backend ray: the cluster to join (auto, or ray://HOST:PORT); "
                                       "default: start a local Ray with --jobs CPUs")
    preset: str | None = option(None, "judge the claims under paper (Table II's values), tuned (gpc/presets.py) or "
                                      "a preset FILE (TOML, as gpc tune writes it: its settings for the envs and "
                                      "learners it names, on top of its base variant); default: the paper's studies "
                                      "under both paper and tuned, each verdict in its own column, the teachers "
                                      "study under tuned", metavar="paper|tuned|FILE")
    first_seed: int = option(ex.FIRST_SEED, f"the first training seed (default {ex.FIRST_SEED}: apart from every seed "
                                            "the presets were searched, hand-tuned or checked on)", type=int,
                             metavar="SEED")
    out: Path | None = option(None, "output folder (default recordings/reproduce-<time>/); finished runs there are "
                                    "not rerun", type=Path)

    def check(self) -> None:
        """At least one seed and episode; known envs; teacher models only for the teachers study."""
        if self.seeds < 1 or (self.episodes is not None and self.episodes < 1):
            raise CLIError("--seeds and --episodes must be at least 1")
        if self.total_steps is not None:
            if self.study != "teachers":
                raise CLIError("--total-steps is an option of the teachers study (gpc reproduce teachers): the "
                               "paper's studies count episodes")
            if self.total_steps < 1 or self.episodes is not None:
                raise CLIError("--total-steps is a budget of steps of at least 1, instead of --episodes")
        if self.first_seed < 0:
            raise CLIError(f"--first-seed must be 0 or more, got {self.first_seed}")
        try:
            rates = self.rates()
        except ValueError:
            rates = ()
        if not rates or any(not 0.0 < g <= 1.0 for g in rates):
            raise CLIError(f"--feedback-rates takes comma-separated rates in (0, 1], e.g. 0.05,0.2; got "
                           f"{self.feedback_rates!r}")
        envs = self.env_names()
        if not envs or any(e not in ex.ENVS for e in envs):
            raise CLIError(f"--envs takes a comma-separated list of {', '.join(ex.ENVS)}; got {self.envs!r}")
        if self.teacher_models is not None:
            if self.study != "teachers":
                raise CLIError("--teacher-models is an option of the teachers study (gpc reproduce teachers)")
            chosen = self.models()
            if not chosen or any(m not in ex.TEACHER_CASES for m in chosen):
                raise CLIError(f"--teacher-models takes a comma-separated list of {', '.join(ex.TEACHER_CASES)}; "
                               f"got {self.teacher_models!r}")

    def presets(self) -> tuple[str, ...]:
        """The built-in presets to run (none when ``--preset`` names a file)."""
        if self.preset is None:
            return ("tuned",) if self.study == "teachers" else ex.PRESETS
        return (self.preset,) if self.preset in ex.PRESETS else ()

    def rates(self) -> tuple[float, ...]:
        """The feedback rates of ``--feedback-rates``."""
        return tuple(float(g) for g in self.feedback_rates.split(",") if g.strip())

    def env_names(self) -> tuple[str, ...]:
        """The environments of ``--envs``."""
        return tuple(e.strip() for e in self.envs.split(",") if e.strip())

    def models(self) -> list[str] | None:
        """The teacher models of ``--teacher-models`` (None: all)."""
        if self.teacher_models is None:
            return None
        return [m.strip() for m in self.teacher_models.split(",") if m.strip()]


def add_reproduce(sub: Any) -> None:
    """The ``reproduce`` subcommand's arguments."""
    parser = sub.add_parser("reproduce", help="run the paper's studies",
                            description="Run the paper's studies with simulated teachers and summarise them.")
    ReproduceOptions.add_to(parser)


def planned_runs(options: ReproduceOptions, presets: Any = None) -> list[ex.Run]:
    """The runs of the studies asked for, with a preset file's settings where it has them.

    The ablation's follow-ups (cases iii and iv) are not among them: they come from the results of i and ii.
    """
    studies = ex.STUDIES if options.study == "all" else (options.study,)
    variants = options.presets() or ((presets.base,) if presets is not None else ("tuned",))
    runs = [run for study in studies for run in ex.plan_presets(study, options.seeds, options.episodes,
                                                                options.env_names(), variants, options.first_seed,
                                                                options.rates(), options.total_steps or 0)]
    chosen = options.models()
    if chosen is not None:
        runs = [r for r in runs if r.case.removesuffix(ex.CREDIT) in chosen]
    return ex.with_preset(runs, presets) if presets is not None else runs


RUN_BYTES = 200_000
"""Room one run's results may take (its JSON under runs/, its rows in episodes.csv)."""

OUTPUT_BYTES = 20_000_000
"""Room for the files written from the runs (curves.rrd, the summaries) besides the runs' own."""


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``gpc reproduce``: plan, run (resumable, interruptible), write the tables, the verdicts and the curves."""
    options = ReproduceOptions.from_args(args)
    jobs = options.jobs or os.cpu_count() or 1
    backend = make_backend(options.backend, jobs, options.address)  # before any output: a missing Ray is exit 2
    presets, labels = None, {}
    if options.preset is not None and options.preset not in ex.PRESETS:
        try:
            presets = load_preset_file(options.preset)
        except PresetFileError as exc:
            raise CLIError(f"--preset takes paper, tuned or a preset file: {exc}") from None
        labels = {presets.base: f"{Path(options.preset).name} (on {presets.base})"}
    out = options.out or Path("recordings") / f"reproduce-{time.strftime('%Y%m%d-%H%M%S')}"
    runs = planned_runs(options, presets)
    with Outputs() as outputs:  # checked and locked before the first run: two sweeps in one folder would race
        outputs.folder(out, "the reproduction's folder", need_bytes=RUN_BYTES * len(runs) + OUTPUT_BYTES,
                       file_bytes=OUTPUT_BYTES)
        started = time.perf_counter()
        interrupted, results = _sweep(options, runs, presets, out, jobs, backend, started)
        seconds = time.perf_counter() - started
        cells = ex.write_outputs(out, results, seconds, labels)
        from viz.curves import write_curves

        with writing(out / "curves.rrd", "the curves"):
            write_curves(out / "curves.rrd", ex.curve_cells(cells, labels))
    print(_for_terminal((out / "summary.md").read_text(encoding="utf-8")))
    print(f"wrote {out / 'episodes.csv'}, {out / 'summary.md'}, {out / 'summary.json'} and {out / 'curves.rrd'} "
          f"({seconds / 60:.1f} min)", file=sys.stderr)
    return EXIT_INTERRUPTED if interrupted else 0


def _sweep(options: ReproduceOptions, runs: list[ex.Run], presets: Any, out: Path, jobs: int, backend: Any,
           started: float) -> tuple[bool, dict]:
    """Every run not stored yet (the ablation's follow-ups after their cases); (interrupted, every result).

    SIGINT/SIGTERM let the running sessions finish and keep them; what there is is written, and the command exits
    with 130. A run that fails is reported and the others are kept.
    """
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

    def notice(text: str) -> None:
        print(f"gpc reproduce: {text}", file=sys.stderr)

    try:
        with StopFlag() as stop:
            results = ex.run_sweep(runs, out, jobs, progress, stop=stop, backend=backend, notice=notice)
            if any(r.study == "active-learning" for r in runs) and not stop():
                follow = ex.follow_up(runs, results)
                if presets is not None:
                    follow = ex.with_preset(follow, presets)
                results.update(ex.run_sweep(follow, out, jobs, progress, stop=stop, backend=backend, notice=notice))
        if stop.signal is not None:
            raise KeyboardInterrupt
        return False, results
    except (KeyboardInterrupt, ex.SweepError) as exc:
        reason = "interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)
        print(f"gpc reproduce: {reason}; finished runs are kept and the next call resumes", file=sys.stderr)
        return True, ex.load_results(out)


def _for_terminal(summary: str) -> str:
    """The summary without the claims a partial run cannot judge (one line says how many; the file keeps them)."""
    lines = summary.splitlines()
    absent = [line for line in lines if "**not evaluated** (not in this run" in line]
    if not absent:
        return summary
    kept = [line for line in lines if line not in absent]
    return "\n".join([*kept, "", f"{plural(len(absent), 'claim')} not evaluated: this run has none of their cells "
                                 f"(summary.md lists them)."])
