"""``gpc reproduce``: the paper's studies with simulated teachers, and the verdicts on its claims.

``sweep`` plans the runs and executes them (resumable, on a process pool or Ray), ``report`` turns them into
tables, ``claims`` judges the claims of the paper's Sec. V and VI (and the teachers study's hypotheses),
``command`` is the command line. The names below are the package's public face, loaded on first use (PEP 562):
the command's options need only the sweep's names, and the report's statistics (scipy) load when a sweep is
summarised.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gpc.app.experiments.report import (
        CSV_FIELDS,
        PAPER_MEAN_ALR,
        Cell,
        claim_lines,
        curve_cells,
        summarize_runs,
        verdicts,
        write_csv,
        write_json,
        write_outputs,
        write_summary,
    )
    from gpc.app.experiments.sweep import (
        ALL_STUDIES,
        CREDIT,
        ENVS,
        ERRORS,
        EVAL_EPISODES,
        EVAL_SEED,
        FEEDBACK_RATES,
        FIRST_SEED,
        LEARNERS,
        PRESETS,
        REQUIRED,
        STUDIES,
        TEACHER_CASES,
        TUNING_SEEDS,
        UNTAUGHT,
        Run,
        SweepError,
        execute,
        follow_up,
        load_result,
        load_results,
        overlap,
        plan,
        plan_presets,
        run_settings,
        run_sweep,
        shared,
        teacher_delay,
        with_preset,
    )

_REPORT = ("CSV_FIELDS", "PAPER_MEAN_ALR", "Cell", "claim_lines", "curve_cells", "summarize_runs", "verdicts",
           "write_csv", "write_json", "write_outputs", "write_summary")
_SWEEP = ("ALL_STUDIES", "CREDIT", "ENVS", "ERRORS", "EVAL_EPISODES", "EVAL_SEED", "FEEDBACK_RATES", "FIRST_SEED",
          "LEARNERS",
          "PRESETS", "REQUIRED", "STUDIES", "TEACHER_CASES", "TUNING_SEEDS", "UNTAUGHT", "Run", "SweepError",
          "execute", "follow_up", "load_result", "load_results", "overlap", "plan", "plan_presets", "run_settings",
          "run_sweep", "shared", "teacher_delay", "with_preset")
_HOMES = {**dict.fromkeys(_REPORT, "report"), **dict.fromkeys(_SWEEP, "sweep")}

__all__ = [
    "ALL_STUDIES",
    "CREDIT",
    "CSV_FIELDS",
    "ENVS",
    "ERRORS",
    "EVAL_EPISODES",
    "EVAL_SEED",
    "FEEDBACK_RATES",
    "FIRST_SEED",
    "LEARNERS",
    "PAPER_MEAN_ALR",
    "PRESETS",
    "REQUIRED",
    "STUDIES",
    "TEACHER_CASES",
    "TUNING_SEEDS",
    "UNTAUGHT",
    "Cell",
    "Run",
    "SweepError",
    "claim_lines",
    "curve_cells",
    "execute",
    "follow_up",
    "load_result",
    "load_results",
    "overlap",
    "plan",
    "plan_presets",
    "run_settings",
    "run_sweep",
    "shared",
    "summarize_runs",
    "teacher_delay",
    "verdicts",
    "with_preset",
    "write_csv",
    "write_json",
    "write_outputs",
    "write_summary",
]


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        return getattr(import_module(f"gpc.app.experiments.{_HOMES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
