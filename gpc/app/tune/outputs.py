"""What a search leaves in its folder, and the words its progress lines use.

``trials.jsonl`` (one line per finished trial, read back to resume), ``trials.csv``, ``tune.rrd`` and
``best.toml`` (the best settings as a preset file).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from gpc import presets as preset_table
from gpc.app.common import CLIError, plural
from gpc.app.outputs import write_file
from gpc.app.tune.space import NOISE_RATIO, Dimension, Task, start_space

__all__ = ["best_trial", "clipped_start", "floats", "format_seeds", "origin", "read_trials", "seed_range",
           "tied_noise", "write_best", "write_recording", "write_table"]


def read_trials(out: Path) -> list[dict]:
    """The finished trials stored in ``out/trials.jsonl`` (lines that do not parse are skipped)."""
    path = out / "trials.jsonl"
    if not path.is_file():
        return []
    records = []
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise CLIError(f"{path} is not UTF-8 text (byte {exc.start}): it is not what gpc tune wrote; restore it, "
                       "or use another --out") from None
    for line in text.splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut short by a kill
        if isinstance(record, dict) and {"params", "state", "objective", "per_seed"} <= set(record):
            records.append(record)
    for i, record in enumerate(records):
        record["number"] = i
    return records


def origin(task: Task) -> str:
    """Where a search starts, in words."""
    if not task.start:
        return task.base
    return f"a preset file ({task.base} with {plural(len(task.start), 'setting')} changed)"


def clipped_start(task: Task) -> list[str]:
    """The starting point's values that lie outside their searched range ("threshold 3 → 0.95")."""
    return [f"{dim.name} {raw:.4g} → {dim.clip(raw):.4g}" for dim, raw in start_space(task) if dim.clip(raw) != raw]


def tied_noise(records: list[dict], start: dict[str, float]) -> list[dict]:
    """The trials, those stored before the policy's noise was searched given the ratio they ran at.

    Their noise followed the variance from the starting point's, so their ratio σ_n/√c_p is the start's.
    """
    if NOISE_RATIO in start:
        for record in records:
            record["params"].setdefault(NOISE_RATIO, start[NOISE_RATIO])
    return records


def best_trial(records: list[dict]) -> dict | None:
    """The finished (not pruned) trial with the highest objective."""
    complete = [r for r in records if r["state"] == "complete" and math.isfinite(r["objective"])]
    return max(complete, key=lambda r: r["objective"]) if complete else None


def floats(per_seed: list) -> list:
    """Per-seed returns as plain floats (a seed's row of conditions as a list)."""
    return [[float(v) for v in x] if isinstance(x, list | tuple) else float(x) for x in per_seed]


def seed_range(seeds: int) -> str:
    """"seed 0" or "seeds 0–K−1": the training seeds of a trial."""
    return "seed 0" if seeds == 1 else f"seeds 0–{seeds - 1}"


def format_seeds(per_seed: list, sep: str = " ") -> str:
    """Per-seed returns in a line; a seed's returns under several conditions joined by "/"."""
    return sep.join("/".join(f"{v:.1f}" for v in x) if isinstance(x, list | tuple) else f"{x:.1f}"
                    for x in per_seed)


def write_table(path: Path, records: list[dict], dims: list[Dimension]) -> None:
    """``trials.csv``: one row per trial, its state, objective, per-seed returns and every searched value."""
    fh = io.StringIO(newline="")
    writer = csv.writer(fh)
    writer.writerow(["trial", "state", "objective", "per_seed", "seconds", *[d.name for d in dims]])
    for r in records:
        writer.writerow([r["number"], r["state"], f"{r['objective']:.2f}",
                         format_seeds(r["per_seed"]), f"{r.get('seconds', 0.0):.1f}",
                         *[f"{r['params'].get(d.name, float('nan')):.6g}" for d in dims]])
    write_file(path, fh.getvalue(), "the table of trials")


def write_recording(path: Path, records: list[dict], dims: list[Dimension]) -> None:
    """``tune.rrd``: the objective per trial and the best so far (timeline ``trial``), each setting vs objective."""
    import rerun as rr

    from viz.stream import memory_stream, write_whole

    rec, memory = memory_stream("gpc-tune")  # written whole at the end: a full disk is an OSError here
    best = -math.inf
    for r in records:
        rec.set_time("trial", sequence=r["number"])
        rec.log(f"objective/{r['state']}", rr.Scalars(r["objective"]))
        if r["state"] == "complete":
            best = max(best, r["objective"])
        if math.isfinite(best):
            rec.log("objective/best_so_far", rr.Scalars(best))
    for d in dims:
        points = [(math.log10(r["params"][d.name]) if d.log else r["params"][d.name], r["objective"])
                  for r in records if d.name in r["params"]]
        if points:
            label = ("log10_" if d.log else "") + d.name.replace("[", "_").replace("]", "")
            colors = [(80, 160, 255) if r["state"] == "complete" else (160, 160, 160) for r in records
                      if d.name in r["params"]]
            rec.log(f"settings/{label}", rr.Points2D(points, colors=colors, radii=0.5), static=True)
    write_whole(rec, memory, path)


def write_best(path: Path, task: Task, best: dict, searcher: str, total: int) -> Path:
    """``best.toml``: the best trial's settings as a preset file on top of the task's base variant."""
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in task.settings(best["params"]).items()}
    per_seed = format_seeds(best["per_seed"], ", ")
    what = ("smallest margin over the targets" if task.conditions else
            "lowest no-feedback return" if task.objective == "worst" else "mean no-feedback return")
    comments = [f"gpc tune {task.env} --learner {task.learner}: {task.describe()}, training {seed_range(task.seeds)}",
                f"best of {total} trials ({searcher}): trial {best['number']}, {what} "
                f"{best['objective']:.1f} (per seed: {per_seed})"]
    return preset_table.write_preset_file(
        path, preset_table.PresetFile(task.base, {(task.env, task.learner): settings}), comments)
