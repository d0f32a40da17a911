"""A sweep's runs as tables and verdicts: ``episodes.csv``, ``summary.md`` and ``summary.json``.

Runs are grouped into cells (every seed of one setting under one preset, ``Cell``). Every claim is judged once per
preset the sweep ran (Table II's values and the tuned presets by default), a learner with one setting for both
(COACH) lending its cells to each. ``summary.md`` says which seeds were used and why they are out of sample, has a
table per study, the ablation's feedback and learning rates beside the paper's, and the claim table with one verdict
column per preset; ``summary.json`` holds the same for machines, each preset's verdicts under its name, and is what
``docs/make_reproduction_section.py`` turns into the README's and ``docs/reproduction.md``'s tables. No table prints
"nan": a number that does not exist is "–". ``viz.curves`` draws the cells' curves (``curves.rrd``).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpc.app.experiments import claims as claim_table
from gpc.app.experiments.claims import PAPER_MEAN_ALR
from gpc.app.experiments.sweep import (
    ALL_STUDIES,
    ENVS,
    LEARNERS,
    PRESETS,
    STUDIES,
    TUNING_SEEDS,
    UNTAUGHT,
    overlap,
    shared,
)
from gpc.app.outputs import write_file
from gpc.envs import TASKS
from gpc.stats import sample_sd, walking_mean

__all__ = ["CSV_FIELDS", "LABELS", "PAPER_MEAN_ALR", "Cell", "claim_lines", "column_cells", "columns",
           "curve_cells", "summarize_runs", "verdicts", "write_csv", "write_json", "write_outputs", "write_summary"]

LABELS = {"paper": "Table II", "tuned": "tuned"}
"""How the tables name the built-in presets."""


@dataclass
class Cell:
    """The replicates of one setting under one preset."""

    study: str
    env: str
    learner: str
    case: str
    error_rate: float
    feedback_rate: float
    preset: str = "tuned"
    results: list[dict] = field(default_factory=list)
    tag: str = ""

    @property
    def label(self) -> str:
        """A short name for tables and curves (with the ``tag``, e.g. the preset's name, in brackets)."""
        if self.case == UNTAUGHT:
            return f"{self.env}, untaught policy"
        parts = [self.env, self.learner + (f" ({self.case})" if self.case else "")]
        parts.append(f"e={self.error_rate:g}")
        if self.study != "active-learning":
            parts.append(f"γ={self.feedback_rate:g}")
        return ", ".join(parts) + (f" [{self.tag}]" if self.tag else "")

    @property
    def shared(self) -> bool:
        """One setting serves every preset (COACH; GPC-NS where it has no tuned preset)."""
        return shared(self.env, self.learner)

    def curve(self, key: str) -> np.ndarray:
        """``(seeds, episodes)`` of a per-episode quantity."""
        return np.array([[e[key] for e in r["episodes"]] for r in self.results], dtype=np.float64)

    def finals(self) -> np.ndarray:
        """Per seed: the no-feedback evaluation return of the final policy."""
        return np.array([r["eval_return"] for r in self.results], dtype=np.float64)

    def final(self) -> tuple[float, float]:
        """The no-feedback evaluation return of the final policies: mean and sample sd (ddof = 1) over seeds."""
        values = self.finals()
        return float(values.mean()), sample_sd(values)

    def ci95(self) -> tuple[float, float]:
        """The 95 % interval of the mean final return (Student's t over the seeds; NaN below two seeds)."""
        values = self.finals()
        if values.size < 2:
            return math.nan, math.nan
        from scipy import stats

        half = float(stats.t.ppf(0.975, values.size - 1) * values.std(ddof=1) / math.sqrt(values.size))
        return float(values.mean() - half), float(values.mean() + half)

    def episodes_to(self, threshold: float) -> float:
        """The mean (over seeds) first episode whose training return reaches ``threshold``; NaN if some never do."""
        firsts = []
        for returns in self.curve("return"):
            hit = np.flatnonzero(returns >= threshold)
            if not hit.size:
                return float("nan")
            firsts.append(hit[0] + 1)
        return float(np.mean(firsts)) if firsts else float("nan")

    def area(self) -> float:
        """The mean training return over all episodes (the area under the learning curve), mean over seeds."""
        values = self.curve("return")
        return float(values.mean()) if values.size else float("nan")

    def corrections(self) -> float:
        """The mean total number of corrections."""
        return float(self.curve("corrections").sum(axis=1).mean())

    def feedback(self) -> float:
        """The mean fraction of steps with feedback (NaN without episodes)."""
        values = self.curve("feedback_rate")
        return float(values.mean()) if values.size else float("nan")

    def key(self) -> tuple:
        """The claim table's name for this cell (``claims.CellKey``)."""
        return (self.study, self.env, self.learner, self.case, self.error_rate, self.feedback_rate)

    def instance_rates(self, normalised: bool = True) -> np.ndarray:
        """``(seeds, instances)`` learning rate per feedback instance (Fig. 6), NaN-padded to the longest seed."""
        rows = [np.asarray(r.get("correction_rates", []), dtype=np.float64)
                / (r["rate_range"][1] if normalised and r.get("rate_range") else 1.0) for r in self.results]
        width = max((row.size for row in rows), default=0)
        out = np.full((len(rows), width), np.nan)
        for i, row in enumerate(rows):
            out[i, :row.size] = row
        return out

    def rate_ends(self) -> tuple[float, float]:
        """The normalised learning rate at the first and the last feedback instance; NaN without corrections.

        Each seed's rates after a walking mean of 3, then the mean over seeds.
        """
        rates = self.instance_rates()
        if not rates.size or not np.isfinite(rates).any():
            return math.nan, math.nan
        lr = walking_mean(np.nanmean(rates, axis=0))
        return float(lr[0]), float(lr[-1])


def summarize_runs(results: Iterable[dict]) -> list[Cell]:
    """Group run results into cells, in a stable order."""
    cells: dict[tuple, Cell] = {}
    for result in results:
        run = result["run"]
        key = (run["study"], run["env"], run["learner"], run["case"], run["error_rate"], run["feedback_rate"],
               run.get("preset", "tuned"))
        if key not in cells:
            cells[key] = Cell(*key)
        cells[key].results.append(result)
    for cell in cells.values():  # by seed, whatever order the runs finished in: the bootstrap then repeats exactly
        cell.results.sort(key=lambda r: r["run"]["seed"])
    order = {name: i for i, name in enumerate(ALL_STUDIES)}
    env_order = {name: i for i, name in enumerate(ENVS)}
    learner_order = {name: i for i, name in enumerate(LEARNERS)}
    return sorted(cells.values(), key=lambda c: (order.get(c.study, 9), env_order.get(c.env, 9), c.case == UNTAUGHT,
                                                 c.case, learner_order.get(c.learner, 9), c.feedback_rate,
                                                 c.error_rate, _preset_order(c.preset)))


def _preset_order(name: str) -> tuple[int, str]:
    return (PRESETS.index(name) if name in PRESETS else len(PRESETS), name)


def columns(cells: Sequence[Cell]) -> list[str]:
    """The presets the claims are judged under: those of the cells a preset changes (else of every cell)."""
    own = {c.preset for c in cells if not c.shared} or {c.preset for c in cells}
    return sorted(own, key=_preset_order)


def column_cells(cells: Sequence[Cell], column: str, every: Sequence[str] | None = None) -> list[Cell]:
    """The cells that judge the claims under ``column``: its own, and the shared ones it has no own cell for."""
    every = columns(cells) if every is None else every
    if len(every) <= 1:
        return list(cells)
    own = [c for c in cells if c.preset == column]
    keys = {c.key() for c in own}
    lent = [c for c in cells if c.preset != column and c.shared and c.key() not in keys]
    keys |= {c.key() for c in lent}
    return [c for c in cells if c in own or c in lent]


def curve_cells(cells: Sequence[Cell], labels: Mapping[str, str] | None = None) -> list[Cell]:
    """The cells with learning curves (not the untaught policy), each tagged with its preset where there are two.

    ``viz.curves`` names a curve by its cell's label: the tag keeps a cell's two presets apart.
    """
    every = columns(cells)
    names = {**LABELS, **(labels or {})}
    out = [c for c in cells if c.case != UNTAUGHT]
    for c in out:
        c.tag = "" if len(every) <= 1 or c.shared else names.get(c.preset, c.preset)
    return out


CSV_FIELDS = ["study", "case", "preset", "env", "learner", "error_rate", "feedback_rate", "seed", "episode", "return",
              "corrections", "feedback_fraction", "mean_learning_rate", "normalised_learning_rate",
              "dictionary_size", "eval_return"]


def write_csv(path: Path, results: Iterable[dict]) -> None:
    """One row per run × episode; the final policy's evaluation return on each run's last row.

    An untaught run has one row, with its evaluation return alone.
    """
    fh = io.StringIO(newline="")
    writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
    writer.writeheader()
    for result in sorted(results, key=lambda r: r["key"]):
        run = result["run"]
        head = {"study": run["study"], "case": run["case"], "preset": run.get("preset", "tuned"),
                "env": run["env"], "learner": run["learner"], "error_rate": run["error_rate"],
                "feedback_rate": run["feedback_rate"], "seed": run["seed"]}
        if not result["episodes"]:
            writer.writerow({**head, "eval_return": round(result["eval_return"], 3)})
        last = len(result["episodes"]) - 1
        for e in result["episodes"]:
            writer.writerow({
                **head, "episode": e["episode"], "return": round(e["return"], 3), "corrections": e["corrections"],
                "feedback_fraction": round(e["feedback_rate"], 5),
                "mean_learning_rate": _num(e["mean_learning_rate"]),
                "normalised_learning_rate": _num(e["normalised_learning_rate"]),
                "dictionary_size": e["dictionary_size"],
                "eval_return": round(result["eval_return"], 3) if e["episode"] == last else "",
            })
    write_file(path, fh.getvalue(), "the table of episodes")


def _num(value: float) -> str | float:
    return "" if value is None or not np.isfinite(value) else round(float(value), 5)


def _finite(value: Any) -> bool:
    return value is not None and isinstance(value, int | float) and math.isfinite(value)


def _f(value: float | None, digits: int = 1) -> str:
    """A number at a fixed precision ("–" for a missing one; no "-0.0")."""
    if not _finite(value):
        return "–"
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text


def _p(value: float | None) -> str:
    if not _finite(value):
        return "–"
    return "< 0.001" if value < 0.001 else f"{value:.3f}"


def verdicts(cells: list[Cell], claims: tuple = claim_table.CLAIMS) -> list[claim_table.Verdict]:
    """The verdict on each claim (the paper's, ``claims.CLAIMS``, by default) from these cells (one preset's)."""
    return claim_table.judge_all({cell.key(): cell.results for cell in cells}, claims)


# ------------------------------------------------------------------------------------------ the claim table
def evidence(test: Mapping[str, Any]) -> str:
    """One comparison's numbers, at the precision its magnitude needs (3 decimals below 1, else 1)."""
    values = [test.get(k) for k in ("mean_a", "mean_b", "loss_a", "loss_b", "difference", "value")]
    finite = [abs(v) for v in values if _finite(v)]
    d = 3 if finite and max(finite) < 1 else 1
    d = 4 if finite and max(finite) < 0.1 else d
    ci = test.get("ci95") or [None, None]
    interval = f"[{_f(ci[0], d)}, {_f(ci[1], d)}]"
    if "loss_a" in test:
        return (f"losses {_f(test['loss_a'], d)} vs {_f(test['loss_b'], d)}, difference "
                f"{_f(test['difference'], d)} {interval}")
    if "mean_a" not in test:
        return test.get("note", "")
    if "tolerance" in test:  # a value the paper reports
        return (f"{_f(test['mean_a'], d)} ± {_f(test['sd_a'], d)} vs the paper's {_f(test['value'], d)} "
                f"(±{_f(test['tolerance'], d)}), mean {interval}, {_f(test.get('ratio'), 2)}× the paper's")
    if "mean_b" not in test:
        return f"{_f(test['mean_a'], d)} ± {_f(test['sd_a'], d)} vs {_f(test['value'], d)}, mean {interval}"
    if test.get("test", "").startswith("paired"):  # a gain over a baseline
        return (f"{_f(test['mean_a'], d)} ± {_f(test['sd_a'], d)} vs {_f(test['mean_b'], d)} ± {_f(test['sd_b'], d)}, "
                f"gain {_f(test['difference'], d)} {interval} (margin {_f(test['value'], d)})")
    return (f"{_f(test['mean_a'], d)} ± {_f(test['sd_a'], d)} vs {_f(test['mean_b'], d)} ± {_f(test['sd_b'], d)}, "
            f"difference {_f(test['difference'], d)} {interval}, g = {_f(test.get('effect_size'), 2)}")


def _status(claim: Mapping[str, Any]) -> str:
    return f"**{claim['status']}**" + (f" ({claim['reason']})" if claim.get("reason") else "")


def _quote(claim: Mapping[str, Any], limit: int | None = None) -> str:
    quote = claim["quote"].replace("|", "/")
    if limit and len(quote) > limit:
        quote = quote[: limit - 1].rstrip() + "…"
    return f"“{quote}”" + (f" ({claim['note']})" if claim.get("note") else "")


def claim_lines(by_column: Mapping[str, Sequence[Mapping[str, Any]]], labels: Mapping[str, str] | None = None,
                quote_limit: int | None = None) -> list[str]:
    """The claim table (markdown): a row per claim, a verdict per preset; a row per comparison, each preset's test.

    Args:
        by_column: per preset, the verdicts as ``summary.json`` holds them (``Verdict.as_json``), in one order.
        labels: the presets' names in the header.
        quote_limit: shorten the quotes to this many characters.
    """
    names = list(by_column)
    labels = {**LABELS, **(labels or {})}
    head = ["claim", "section", *[labels.get(n, n) for n in names], "comparison"]
    head += [f"{labels.get(n, n)}: p, evidence" for n in names]
    lines = [_row(head), "|" + "---|" * len(head)]
    for claims in zip(*by_column.values(), strict=True):
        first = claims[0]
        lines.append(_row([_quote(first, quote_limit), first["section"], *[_status(c) for c in claims], "",
                           *["" for _ in names]]))
        for i in range(max(len(c["tests"]) for c in claims)):
            tests = [c["tests"][i] if i < len(c["tests"]) else None for c in claims]
            known = next(t for t in tests if t is not None)
            cells = ["–" if t is None else
                     f"{'✓' if t['passed'] else '✗'} {_p(t.get('p'))}; {t['test']}, n "
                     f"{'/'.join(str(n) for n in t['n'])}: {evidence(t)}" for t in tests]
            lines.append(_row(["↳", "", *["" for _ in names], known["comparison"].replace("|", "/"), *cells]))
    return lines


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def counts(found: Sequence[Mapping[str, Any]]) -> str:
    """"H held, N not held, E not evaluated" of one preset's verdicts."""
    held = sum(c["status"] == "held" for c in found)
    failed = sum(c["status"] == "not held" for c in found)
    return f"{held} held, {failed} not held, {len(found) - held - failed} not evaluated"


# ------------------------------------------------------------------------------------------ the tables
def cell_json(cell: Cell) -> dict[str, Any]:
    """A cell's numbers as ``summary.json`` stores them (None where a number does not exist)."""
    mean, sd = cell.final()
    low, high = cell.ci95()
    first, last = cell.rate_ends()

    def num(x: float, digits: int = 4) -> float | None:
        return round(float(x), digits) if _finite(x) else None

    return {"study": cell.study, "env": cell.env, "learner": cell.learner, "case": cell.case,
            "error_rate": cell.error_rate, "feedback_rate": cell.feedback_rate, "preset": cell.preset,
            "shared": cell.shared, "label": cell.label, "seeds": len(cell.results),
            "eval_episodes": len(cell.results[0].get("eval_returns", [])) if cell.results else 0,
            "final_mean": num(mean), "final_sd": num(sd), "final_ci95": [num(low), num(high)],
            "mean_training_return": num(cell.area()),
            "episodes_to_solved": num(cell.episodes_to(TASKS[cell.env].solved)) if cell.env in TASKS else None,
            "corrections": num(cell.corrections()), "feedback_fraction": num(cell.feedback()),
            "rate_first": num(first), "rate_last": num(last)}


def _preset_text(cell: Mapping[str, Any], labels: Mapping[str, str]) -> str:
    return "both (one setting)" if cell["shared"] and len(labels) > 1 else labels.get(cell["preset"], cell["preset"])


def study_lines(cells: Sequence[Mapping[str, Any]], labels: Mapping[str, str]) -> list[str]:
    """One study's table of cells (``cell_json``), a row per cell and preset."""
    lines = ["| cell | preset | seeds | final return: mean ± sd [95 % CI] | mean training return | episodes to "
             "solved | corrections | feedback rate | normalised learning rate (first → last feedback instance, "
             "walking mean of 3) |", "|---|---|---|---|---|---|---|---|---|"]
    for c in cells:
        ci = c["final_ci95"]
        solved = "never" if c["episodes_to_solved"] is None and c["mean_training_return"] is not None else \
            _f(c["episodes_to_solved"])
        rates = f"{_f(c['rate_first'], 3)} → {_f(c['rate_last'], 3)}" if _finite(c["rate_first"]) else "–"
        lines.append(f"| {c['label']} | {_preset_text(c, labels)} | {c['seeds']} | {_f(c['final_mean'])} ± "
                     f"{_f(c['final_sd'])} [{_f(ci[0])}, {_f(ci[1])}] | {_f(c['mean_training_return'])} | {solved} | "
                     f"{_f(c['corrections'])} | {_f(c['feedback_fraction'], 3)} | {rates} |")
    return lines


def ablation_json(cells: Sequence[Cell]) -> list[dict[str, Any]]:
    """Per ablation case: its corrections, and its mean learning rate three ways beside the paper's."""
    out = []
    for c in sorted((c for c in cells if c.study == "active-learning"), key=lambda c: (c.case, c.preset)):
        total = c.curve("corrections").sum(axis=1)
        rates = [float(np.mean(r["correction_rates"])) for r in c.results if r.get("correction_rates")]
        steps = np.array([r.get("step_alr", math.nan) for r in c.results], dtype=np.float64)
        var = claim_table.variance_rate(c.results)
        out.append({"case": c.case, "preset": c.preset, "seeds": len(c.results),
                    "corrections_mean": round(float(total.mean()), 2),
                    "corrections_sd": round(sample_sd(total), 2) if total.size > 1 else None,
                    "mean_rate": round(float(np.mean(rates)), 5) if rates else None,
                    "step_alr": round(float(np.nanmean(steps)), 5) if np.isfinite(steps).any() else None,
                    "variance_rate": round(float(np.nanmean(var)), 5) if np.isfinite(var).any() else None,
                    "c_r": c.results[0]["rate_range"][0] if c.results else None,
                    "paper": PAPER_MEAN_ALR.get(c.case)})
    return out


def ablation_lines(rows: Sequence[Mapping[str, Any]], labels: Mapping[str, str]) -> list[str]:
    """The feedback each ablation case got, and its mean learning rate beside the paper's."""
    lines = ["Feedback and learning rate per case (corrections: mean ± sd over seeds; iii and iv are matched to "
             "i and ii per seed and episode). The paper's mean ALR is the mean over the corrections; ours is given "
             "that way, as the mean of eq. (8) over every visited step, and as eq. (8) with the variances "
             "σ_p² + σ_h² in place of the deviations (over the corrections).", "",
             "| case | preset | corrections | mean learning rate (corrections) | mean ALR (every step) | "
             "σ_p² + σ_h² + c_r (corrections) | the paper's |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = _f(r["paper"], 4) if r["paper"] else "– (r_c = 0.4)"
        lines.append(f"| {r['case']} | {labels.get(r['preset'], r['preset'])} | {_f(r['corrections_mean'])} ± "
                     f"{_f(r['corrections_sd'])} | {_f(r['mean_rate'], 4)} | {_f(r['step_alr'], 4)} | "
                     f"{_f(r['variance_rate'], 4)} | {paper} |")
    return lines


def _range(seeds: Sequence[int]) -> str:
    seeds = sorted(set(seeds))
    if not seeds:
        return "none"
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}–{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ", ".join(str(s) for s in seeds)


def seeds_json(cells: Sequence[Cell]) -> dict[str, Any]:
    """Which training and evaluation seeds the runs used, and whether they miss every tuning seed."""
    seeds = sorted({r["run"]["seed"] for c in cells for r in c.results})
    hit = overlap(seeds)
    return {"training": _range(seeds), "per_cell": max((len(c.results) for c in cells), default=0),
            "evaluation": _range(sorted({s + _eval_offset() for s in seeds})),
            "eval_episodes": sorted({len(r.get("eval_returns", [])) for c in cells for r in c.results}),
            "out_of_sample": not hit, "overlaps": hit,
            "tuning": [{"what": what, "seeds": f"{first}–{last}"} for what, first, last in TUNING_SEEDS]}


def _eval_offset() -> int:
    from gpc.app.experiments.sweep import EVAL_SEED

    return EVAL_SEED


def seeds_text(info: Mapping[str, Any]) -> str:
    """The seeds paragraph of ``summary.md`` and ``docs/reproduction.md``."""
    episodes = " or ".join(str(n) for n in info["eval_episodes"]) or "no"
    text = (f"Training seeds {info['training']} ({info['per_cell']} per cell); each final policy is evaluated "
            f"without feedback on {episodes} episodes from evaluation seeds {info['evaluation']} (seed s's from "
            f"{_eval_offset()} + s); final return: the mean over those episodes, mean ± sample sd over the training "
            "seeds, with the mean's 95 % interval (Student's t). ")
    tuning = "\n".join(f"- {t['seeds']}: {t['what']}" for t in info["tuning"])
    if info["out_of_sample"]:
        return text + ("These seeds are disjoint from every seed a search, a hand-tuning or a check of the presets "
                       f"used, so every verdict is out of sample:\n\n{tuning}")
    overlaps = "; ".join(info["overlaps"])
    return text + (f"**These seeds overlap seeds the presets were tuned or checked on** ({overlaps}): the verdicts "
                   "are in sample. `gpc reproduce` without `--first-seed` uses seeds apart from all of these:\n\n"
                   f"{tuning}")


def presets_json(cells: Sequence[Cell], every: Sequence[str], labels: Mapping[str, str]) -> list[dict[str, Any]]:
    """Per preset: its label, and per task whether GPC-NS has a tuned preset of its own."""
    envs = sorted({c.env for c in cells if c.env in TASKS}, key=list(TASKS).index)
    return [{"name": name, "label": labels.get(name, name),
             "gpc_ns_tuned": {env: not shared(env, "gpc-ns") for env in envs}} for name in every]


def presets_text(info: Sequence[Mapping[str, Any]]) -> str:
    """The presets paragraph: what each column is, and what COACH and GPC-NS have."""
    if len(info) == 1:
        return f"Preset: {info[0]['label']}."
    ns = info[0]["gpc_ns_tuned"]
    tuned = [env for env, has in ns.items() if has]
    none = [env for env, has in ns.items() if not has]
    text = ("Every claim is judged under each preset, in its own column: "
            + "; ".join(f"**{p['label']}**" + (" (the paper's Table II values, unit input weights)" if p["name"] ==
                                                 "paper" else " (`gpc/presets.py`; how each was found: "
                                                 "docs/tuning.md)" if p["name"] == "tuned" else "")
                        for p in info)
            + ". COACH has one setting (the paper gives none), so its runs serve both columns.")
    if tuned:
        text += f" GPC-NS has a tuned preset of its own on {', '.join(tuned)}"
        text += f"; on {', '.join(none)} it has none, and its Table II runs serve both columns." if none else "."
    elif none:
        text += " GPC-NS has no tuned preset: its Table II runs serve both columns."
    return text


# ------------------------------------------------------------------------------------------ the outputs
def summary_json(cells: list[Cell], seconds: float | None = None,
                 labels: Mapping[str, str] | None = None) -> dict[str, Any]:
    """What ``summary.json`` holds: the seeds, the presets, every cell, the ablation, and per preset the verdicts."""
    labels = {**LABELS, **(labels or {})}
    every = columns(cells)
    paper = any(c.study in STUDIES for c in cells) or not cells
    ours = any(c.study == "teachers" for c in cells)
    out: dict[str, Any] = {
        "alpha": claim_table.ALPHA, "min_seeds": claim_table.MIN_SEEDS,
        "value_tolerance": claim_table.VALUE_TOLERANCE, "sessions": sum(len(c.results) for c in cells),
        "wall_minutes": round(seconds / 60, 1) if seconds else None, "seeds": seeds_json(cells),
        "presets": {}, "preset_info": presets_json(cells, every, labels),
        "cells": [cell_json(c) for c in cells], "ablation": ablation_json(cells)}
    for name in every:
        chosen = column_cells(cells, name, every)
        entry: dict[str, Any] = {"label": labels.get(name, name)}
        if paper:
            entry["claims"] = [v.as_json() for v in verdicts(chosen)]
        if ours:
            entry["teacher_hypotheses"] = [v.as_json() for v in verdicts(chosen, claim_table.TEACHER_CLAIMS)]
        out["presets"][name] = entry
    if ours and every:  # where the teachers study's tables look for them (docs/make_teachers_section.py)
        main = "tuned" if "tuned" in every else every[0]
        out["teacher_hypotheses"] = out["presets"][main]["teacher_hypotheses"]
    return out


def summary_lines(summary: Mapping[str, Any]) -> list[str]:
    """``summary.md`` from what ``summary_json`` made."""
    labels = {p["name"]: p["label"] for p in summary["preset_info"]}
    lines = ["# Reproduction of the paper's studies", ""]
    if summary["cells"]:
        wall = f" Wall time: {summary['wall_minutes']:.1f} min." if summary.get("wall_minutes") else ""
        lines += [f"{summary['sessions']} sessions.{wall} " + seeds_text(summary["seeds"]), "",
                  presets_text(summary["preset_info"]), ""]
    for study in ALL_STUDIES:
        rows = [c for c in summary["cells"] if c["study"] == study]
        if not rows:
            continue
        lines += [f"## {study}", "", *study_lines(rows, labels), ""]
        if study == "active-learning":
            lines += [*ablation_lines(summary["ablation"], labels), ""]
    for title, key in (("The paper's claims", "claims"), ("The teachers study's hypotheses", "teacher_hypotheses")):
        by_column = {name: entry[key] for name, entry in summary["presets"].items() if key in entry}
        if not by_column:
            continue
        tally = "; ".join(f"{labels.get(n, n)}: {counts(found)}" for n, found in by_column.items())
        lines += [f"## {title}", "",
                  f"{tally}. One-sided tests at α = {summary['alpha']}; a claim holds when every comparison under it "
                  f"does (✓); a tie is not a win; a number the paper reports is reproduced within "
                  f"±{summary['value_tolerance']:.0%} of it; cells need at least {summary['min_seeds']} seeds.", ""]
        lines += claim_lines(by_column, labels)
        lines.append("")
    return lines


def write_summary(path: Path, cells: list[Cell], seconds: float | None = None,
                  labels: Mapping[str, str] | None = None) -> str:
    """``summary.md``: the seeds and presets, a table per study, the ablation's rates and the claim table."""
    text = "\n".join(summary_lines(summary_json(cells, seconds, labels)))
    write_file(path, text, "the summary")
    return text


def write_json(path: Path, cells: list[Cell], seconds: float | None = None,
               labels: Mapping[str, str] | None = None) -> dict[str, Any]:
    """``summary.json``: the same verdicts and tables as ``summary.md``, for machines."""
    data = summary_json(cells, seconds, labels)
    write_file(path, json.dumps(data, indent=1, ensure_ascii=False), "the summary")
    return data


def write_outputs(out: Path, results: dict[str, dict], seconds: float | None = None,
                  labels: Mapping[str, str] | None = None) -> list[Cell]:
    """``episodes.csv``, ``summary.md`` and ``summary.json`` in ``out``; returns the cells (for the curves)."""
    cells = summarize_runs(results.values())
    write_csv(out / "episodes.csv", results.values())
    data = summary_json(cells, seconds, labels)
    write_file(out / "summary.json", json.dumps(data, indent=1, ensure_ascii=False), "the summary")
    write_file(out / "summary.md", "\n".join(summary_lines(data)), "the summary")
    return cells
