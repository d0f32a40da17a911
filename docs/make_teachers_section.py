"""The README's tables of the teachers study, from a ``gpc reproduce teachers`` output folder.

    python docs/make_teachers_section.py recordings/reproduce-teachers

1. The final return (no-feedback evaluation, mean ± sd over seeds) of each learner under each teacher model on
   each task, from ``episodes.csv``.
2. The study's hypotheses with their verdict on each task, from ``summary.json``.
"""

from __future__ import annotations

import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from gpc.app.experiments import TEACHER_CASES

TASKS = ("pendulum", "cartpole", "lunarlander")
COLUMNS = (("gpc", ""), ("gpc", "+credit"), ("gpc-ns", ""), ("coach", ""), ("coach", "+credit"))
HEADS = ("GPC", "GPC, delay found by itself", "GPC-NS", "COACH", "COACH, credit at 0.3 s")


def returns_table(folder: Path) -> list[str]:
    """Model × task, each cell the four learners' final returns."""
    finals: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    with (folder / "episodes.csv").open() as fh:
        for row in csv.DictReader(fh):
            if row["study"] == "teachers" and row["eval_return"] != "":
                finals[(row["env"], row["learner"], row["case"])].append(float(row["eval_return"]))
    present = {case.removesuffix("+credit") for _, _, case in finals}
    models = [m for m in TEACHER_CASES if m in present]
    tasks = [t for t in TASKS if any(k[0] == t for k in finals)]
    seeds = max((len(v) for v in finals.values()), default=0)
    out = [f"Final return, no-feedback evaluation of the final policy, mean ± sd over {seeds} training seeds:", "",
           "| task | teacher model | " + " | ".join(HEADS) + " |", "|---|---|" + "---|" * len(HEADS)]
    for task in tasks:
        for model in models:
            cells = []
            for learner, suffix in COLUMNS:
                values = finals.get((task, learner, model + suffix))
                cells.append("" if not values else f"{np.mean(values):.0f} ± {np.std(values, ddof=1):.0f}"
                             if len(values) > 1 else f"{values[0]:.0f}")
            if any(cells):
                out.append(f"| {task} | {model} | " + " | ".join(cells) + " |")
    return out


def hypotheses_table(folder: Path) -> list[str]:
    """One row per hypothesis, a column per task: ✓ held, ✗ not held, – not evaluated, with p."""
    summary = json.loads((folder / "summary.json").read_text())
    found = summary.get("teacher_hypotheses", [])
    by_name: dict[str, dict[str, dict]] = defaultdict(dict)
    quotes: dict[str, str] = {}
    for claim in found:
        task = next(t for t in TASKS if claim["id"].endswith("-" + t))
        name = claim["id"].removesuffix("-" + task)
        by_name[name][task] = claim
        quotes[name] = claim["quote"]
    counts = {s: sum(c["status"] == s for c in found) for s in ("held", "not held", "not evaluated")}
    out = [f"{counts['held']} held, {counts['not held']} not held, {counts['not evaluated']} not evaluated "
           f"(one-sided tests at α = {summary['alpha']}; at least {summary['min_seeds']} seeds per cell).", "",
           "| hypothesis | " + " | ".join(TASKS) + " |", "|---|" + "---|" * len(TASKS)]
    for name, per_task in by_name.items():
        cells = []
        for task in TASKS:
            claim = per_task.get(task)
            if claim is None or claim["status"] == "not evaluated":
                cells.append("–")
                continue
            test = claim["tests"][0]
            p = test.get("p")
            mark = "✓" if claim["status"] == "held" else "✗"
            cells.append(f"{mark} {test['mean_a']:.0f} vs {test['mean_b']:.0f}, p "
                         + ("< 0.001" if p is not None and p < 0.001 else f"{p:.3f}" if p is not None else "–"))
        out.append(f"| {quotes[name]} | " + " | ".join(cells) + " |")
    return out


def main() -> None:
    folder = Path(sys.argv[1])
    print("\n".join(returns_table(folder)))
    print()
    print("\n".join(hypotheses_table(folder)))


if __name__ == "__main__":
    main()
