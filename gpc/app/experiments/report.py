"""A sweep's runs as tables and verdicts: ``episodes.csv``, ``summary.md`` and ``summary.json``.

Runs are grouped into cells (every seed of one setting, ``Cell``); ``summary.md`` has a table per study, the
ablation's feedback and learning rates beside the paper's, and the verdict on each claim from ``claims``;
``summary.json`` has the verdicts for machines. ``viz.curves`` draws the cells' curves (``curves.rrd``).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpc.app.experiments import claims as claim_table
from gpc.app.experiments.sweep import ALL_STUDIES, ENVS, EVAL_EPISODES, LEARNERS, STUDIES
from gpc.app.outputs import write_file
from gpc.envs import TASKS
from gpc.stats import sample_sd, walking_mean

__all__ = ["CSV_FIELDS", "PAPER_MEAN_ALR", "Cell", "claim_lines", "summarize_runs", "verdicts", "write_csv",
           "write_json", "write_outputs", "write_summary"]


@dataclass
class Cell:
    """The replicates of one setting."""

    study: str
    env: str
    learner: str
    case: str
    error_rate: float
    feedback_rate: float
    results: list[dict] = field(default_factory=list)

    @property
    def label(self) -> str:
        """A short name for tables and curves."""
        parts = [self.env, self.learner + (f" ({self.case})" if self.case else "")]
        parts.append(f"e={self.error_rate:g}")
        if self.study != "active-learning":
            parts.append(f"γ={self.feedback_rate:g}")
        return ", ".join(parts)

    def curve(self, key: str) -> np.ndarray:
        """``(seeds, episodes)`` of a per-episode quantity."""
        return np.array([[e[key] for e in r["episodes"]] for r in self.results], dtype=np.float64)

    def final(self) -> tuple[float, float]:
        """The no-feedback evaluation return of the final policies: mean and sample sd (ddof = 1) over seeds."""
        values = np.array([r["eval_return"] for r in self.results])
        return float(values.mean()), sample_sd(values)

    def episodes_to(self, threshold: float) -> float:
        """The mean (over seeds) first episode whose training return reaches ``threshold``; NaN if some never do."""
        firsts = []
        for returns in self.curve("return"):
            hit = np.flatnonzero(returns >= threshold)
            if not hit.size:
                return float("nan")
            firsts.append(hit[0] + 1)
        return float(np.mean(firsts))

    def area(self) -> float:
        """The mean training return over all episodes (the area under the learning curve), mean over seeds."""
        return float(self.curve("return").mean())

    def corrections(self) -> float:
        """The mean total number of corrections."""
        return float(self.curve("corrections").sum(axis=1).mean())

    def key(self) -> tuple:
        """The claim table's name for this cell (``claims.CellKey``)."""
        return (self.study, self.env, self.learner, self.case, self.error_rate, self.feedback_rate)

    def instance_rates(self, normalised: bool = True) -> np.ndarray:
        """``(seeds, instances)`` learning rate per feedback instance (Fig. 4), NaN-padded to the longest seed."""
        rows = [np.asarray(r.get("correction_rates", []), dtype=np.float64)
                / (r["rate_range"][1] if normalised and r.get("rate_range") else 1.0) for r in self.results]
        width = max((row.size for row in rows), default=0)
        out = np.full((len(rows), width), np.nan)
        for i, row in enumerate(rows):
            out[i, :row.size] = row
        return out


def summarize_runs(results: Iterable[dict]) -> list[Cell]:
    """Group run results into cells, in a stable order."""
    cells: dict[tuple, Cell] = {}
    for result in results:
        run = result["run"]
        key = (run["study"], run["env"], run["learner"], run["case"], run["error_rate"], run["feedback_rate"])
        if key not in cells:
            cells[key] = Cell(*key)
        cells[key].results.append(result)
    for cell in cells.values():  # by seed, whatever order the runs finished in: the bootstrap then repeats exactly
        cell.results.sort(key=lambda r: r["run"]["seed"])
    order = {name: i for i, name in enumerate(ALL_STUDIES)}
    env_order = {name: i for i, name in enumerate(ENVS)}
    learner_order = {name: i for i, name in enumerate(LEARNERS)}
    return sorted(cells.values(), key=lambda c: (order.get(c.study, 9), env_order.get(c.env, 9), c.case,
                                                 learner_order.get(c.learner, 9), c.feedback_rate, c.error_rate))


CSV_FIELDS = ["study", "case", "env", "learner", "error_rate", "feedback_rate", "seed", "episode", "return",
              "corrections", "feedback_fraction", "mean_learning_rate", "normalised_learning_rate",
              "dictionary_size", "eval_return"]


def write_csv(path: Path, results: Iterable[dict]) -> None:
    """One row per run × episode; the final policy's evaluation return on each run's last row."""
    fh = io.StringIO(newline="")
    writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
    writer.writeheader()
    for result in sorted(results, key=lambda r: r["key"]):
        run = result["run"]
        last = len(result["episodes"]) - 1
        for e in result["episodes"]:
            writer.writerow({
                "study": run["study"], "case": run["case"], "env": run["env"], "learner": run["learner"],
                "error_rate": run["error_rate"], "feedback_rate": run["feedback_rate"], "seed": run["seed"],
                "episode": e["episode"], "return": round(e["return"], 3), "corrections": e["corrections"],
                "feedback_fraction": round(e["feedback_rate"], 5),
                "mean_learning_rate": _num(e["mean_learning_rate"]),
                "normalised_learning_rate": _num(e["normalised_learning_rate"]),
                "dictionary_size": e["dictionary_size"],
                "eval_return": round(result["eval_return"], 3) if e["episode"] == last else "",
            })
    write_file(path, fh.getvalue(), "the table of episodes")


def _num(value: float) -> str | float:
    return "" if value is None or not np.isfinite(value) else round(float(value), 5)


# The paper's mean learning rates of the ablation (Sec. V-B), beside ours in the summary.
PAPER_MEAN_ALR = {"i": 0.0386, "iii": 0.0374}


def _ep(value: float) -> str:
    return "never" if np.isnan(value) else f"{value:.1f}"


def _f(value: float | None, digits: int = 1) -> str:
    """A number at a fixed precision ("–" for a missing one)."""
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _p(value: float | None) -> str:
    if value is None:
        return "–"
    return "< 0.001" if value < 0.001 else f"{value:.3f}"


def verdicts(cells: list[Cell], claims: tuple = claim_table.CLAIMS) -> list[claim_table.Verdict]:
    """The verdict on each claim (the paper's, ``claims.CLAIMS``, by default) from these cells."""
    return claim_table.judge_all({cell.key(): cell.results for cell in cells}, claims)


def _evidence(test: dict) -> str:
    """One comparison's numbers, all at the precision its magnitude needs (3 decimals below 1, else 1)."""
    values = [test.get(k) for k in ("mean_a", "mean_b", "loss_a", "loss_b", "difference")]
    finite = [abs(v) for v in values if v is not None and np.isfinite(v)]
    d = 3 if finite and max(finite) < 1 else 1
    ci = test.get("ci95") or [None, None]
    interval = f"[{_f(ci[0], d)}, {_f(ci[1], d)}]"
    if "loss_a" in test:
        return (f"{test['comparison']}: losses {_f(test['loss_a'], d)} vs {_f(test['loss_b'], d)}, difference "
                f"{_f(test['difference'], d)} {interval}")
    if "mean_a" not in test:
        return f"{test['comparison']}: {test.get('note', '')}"
    if "mean_b" not in test:
        return (f"{test['comparison']}: {_f(test['mean_a'], d)} ± {_f(test['sd_a'], d)} vs {_f(test['value'], d)}, "
                f"mean {interval}")
    return (f"{test['comparison']}: {_f(test['mean_a'], d)} ± {_f(test['sd_a'], d)} vs {_f(test['mean_b'], d)} ± "
            f"{_f(test['sd_b'], d)}, difference {_f(test['difference'], d)} {interval}, "
            f"g = {_f(test['effect_size'], 2)}")


def claim_lines(found: list[claim_table.Verdict]) -> list[str]:
    """The claim table of ``summary.md`` (markdown), one row per claim and one per comparison."""
    lines = ["| claim | section | verdict | test | n | p | evidence (mean ± sd, difference [95 % CI], effect size) |",
             "|---|---|---|---|---|---|---|"]
    for v in found:
        quote = v.claim.quote.replace("|", "/")
        status = f"**{v.status}**" + (f" ({v.reason})" if v.reason else "")
        if not v.tests:
            lines.append(f"| “{quote}” | {v.claim.section} | {status} | – | – | – | – |")
            continue
        for i, t in enumerate(v.tests):
            first = i == 0
            mark = "✓" if t["passed"] else "✗"
            lines.append(f"| {'“' + quote + '”' if first else '↳'} | {v.claim.section if first else ''} | "
                         f"{status if first else ''} | {t['test']} | {'/'.join(str(n) for n in t['n'])} | "
                         f"{_p(t['p'])} {mark} | {_evidence(t)} |")
    return lines


def write_summary(path: Path, cells: list[Cell], seconds: float | None = None) -> str:
    """``summary.md``: a table per study, the ablation's feedback and learning rates, and the claim table."""
    lines = ["# Reproduction of the paper's studies", ""]
    if cells:
        seeds = max(len(c.results) for c in cells)
        lines.append(f"Seeds per cell: {seeds}. Final return: no-feedback evaluation of the final policy over "
                     f"{EVAL_EPISODES} episodes, mean ± sample sd over seeds." + (f" Wall time: {seconds / 60:.1f} min."
                                                                                  if seconds else ""))
        lines.append("")
    for study in ALL_STUDIES:
        rows = [c for c in cells if c.study == study]
        if not rows:
            continue
        lines += [f"## {study}", "", "| cell | seeds | final return | mean training return | episodes to solved | "
                  "corrections | feedback rate | normalised learning rate (first → last feedback instance, walking "
                  "mean of 3) |", "|---|---|---|---|---|---|---|---|"]
        for c in rows:
            mean, sd = c.final()
            lr = walking_mean(np.nanmean(c.instance_rates(), axis=0)) if c.instance_rates().size else np.array([])
            fb = np.mean(c.curve("feedback_rate"))
            solved = _ep(c.episodes_to(TASKS[c.env].solved))
            lr_text = f"{_f(lr[0], 3)} → {_f(lr[-1], 3)}" if lr.size else "–"
            lines.append(f"| {c.label} | {len(c.results)} | {mean:.1f} ± {_f(sd)} | {c.area():.1f} | {solved} | "
                         f"{c.corrections():.1f} | {fb:.3f} | {lr_text} |")
        lines.append("")
        if study == "active-learning":
            lines += _ablation_lines(rows)
    paper = any(c.study in STUDIES for c in cells) or not cells
    ours = any(c.study == "teachers" for c in cells)
    for title, claims, shown in (("The paper's claims", claim_table.CLAIMS, paper),
                                 ("The teachers study's hypotheses", claim_table.TEACHER_CLAIMS, ours)):
        if not shown:
            continue
        found = verdicts(cells, claims)
        held = sum(v.status == "held" for v in found)
        failed = sum(v.status == "not held" for v in found)
        lines += [f"## {title}", "",
                  f"{held} held, {failed} not held, {len(found) - held - failed} not evaluated. One-sided tests at "
                  f"α = {claim_table.ALPHA}; a claim holds when every comparison under it does (✓); a tie is not a "
                  f"win; cells need at least {claim_table.MIN_SEEDS} seeds.", ""]
        lines += claim_lines(found)
        lines.append("")
    text = "\n".join(lines)
    write_file(path, text, "the summary")
    return text


def _ablation_lines(rows: list[Cell]) -> list[str]:
    """The feedback each ablation case got, and its mean learning rate beside the paper's."""
    lines = ["Feedback and learning rate per case (corrections: mean ± sd over seeds; iii and iv are matched to "
             "i and ii per seed and episode). The paper's mean ALR is the mean over the corrections; ours is given "
             "that way, as the mean of eq. (8) over every visited step, and as eq. (8) with the variances "
             "σ_p² + σ_h² in place of the deviations (over the corrections).", "",
             "| case | corrections | mean learning rate (corrections) | mean ALR (every step) | "
             "σ_p² + σ_h² + c_r (corrections) | the paper's |", "|---|---|---|---|---|---|"]
    for c in sorted(rows, key=lambda c: c.case):
        total = c.curve("corrections").sum(axis=1)
        rates = [np.mean(r["correction_rates"]) for r in c.results if r.get("correction_rates")]
        steps = [r.get("step_alr", float("nan")) for r in c.results]
        step = float(np.nanmean(steps)) if np.isfinite(steps).any() else float("nan")
        paper = PAPER_MEAN_ALR.get(c.case)
        var = [r.get("correction_variance", float("nan")) for r in c.results]
        var_rate = float(np.nanmean(var)) + c.results[0]["rate_range"][0] if np.isfinite(var).any() else float("nan")
        lines.append(f"| {c.case} | {total.mean():.1f} ± {_f(total.std(ddof=1) if total.size > 1 else float('nan'))} "
                     f"| {_f(float(np.mean(rates)) if rates else float('nan'), 4)} | {_f(step, 4)} | "
                     f"{_f(var_rate, 4)} | "
                     f"{_f(paper, 4) if paper else '– (r_c = 0.4)'} |")
    return [*lines, ""]


def write_json(path: Path, cells: list[Cell]) -> list[dict]:
    """``summary.json``: the same verdicts as ``summary.md``, for machines."""
    data = [v.as_json() for v in verdicts(cells)]
    out: dict[str, Any] = {"alpha": claim_table.ALPHA, "min_seeds": claim_table.MIN_SEEDS, "claims": data}
    if any(c.study == "teachers" for c in cells):
        out["teacher_hypotheses"] = [v.as_json() for v in verdicts(cells, claim_table.TEACHER_CLAIMS)]
    write_file(path, json.dumps(out, indent=1, ensure_ascii=False), "the summary")
    return data


def write_outputs(out: Path, results: dict[str, dict], seconds: float | None = None) -> list[Cell]:
    """``episodes.csv``, ``summary.md`` and ``summary.json`` in ``out``; returns the cells (for the curves)."""
    cells = summarize_runs(results.values())
    write_csv(out / "episodes.csv", results.values())
    write_summary(out / "summary.md", cells, seconds)
    write_json(out / "summary.json", cells)
    return cells
