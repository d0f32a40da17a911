"""``gpc study report``: the participants pooled into ``summary.md``, ``runs.csv`` and ``curves.rrd``.

Each participant's recorded runs of a condition are averaged first (the participant is the unit); learners are
compared over the participants who taught both with an exact paired sign-flip permutation test. The report says
whether credit assignment was on, and gives the participants' age and background (``participants.toml``,
optional) in aggregate only.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpc.app.common import plural
from gpc.app.outputs import Outputs, write_file, writing
from gpc.app.study.protocol import PARTICIPANTS_FILE, TLX_SCALES, load_participants
from gpc.stats import walking_mean

__all__ = ["load_rows", "paired_test", "report"]


def load_rows(out: Path) -> list[dict[str, Any]]:
    """Every finished run under ``out`` (``out/<participant>/<run>/run.json``), by participant and run."""
    rows = []
    for path in sorted(out.glob("*/*/run.json")):
        try:
            row = json.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not UTF-8 text (byte {exc.start}); restore it, or move its run away") from None
        except (json.JSONDecodeError, OSError) as exc:
            raise ValueError(f"{path}: unreadable ({exc})") from None
        if not isinstance(row, dict):
            raise ValueError(f"{path}: not a run this command wrote (a JSON object); restore it, or move it away")
        if row.get("complete"):
            rows.append(row)
    return sorted(rows, key=lambda r: (r["participant"], r["run"]))


def paired_test(a: Sequence[float], b: Sequence[float]) -> dict[str, float]:
    """The exact paired permutation (sign-flip) test of mean(a − b) = 0, two-sided.

    With a handful of participants neither the paired t-test's normality nor the Wilcoxon test's large-sample
    approximation can be checked or trusted; flipping the signs of the paired differences in all 2ⁿ ways gives
    the exact null distribution of their mean, uses their sizes (unlike the sign test) and assumes only that,
    without an effect, a difference is as likely positive as negative. The smallest p it can give is 2 / 2ⁿ
    (0.125 with four participants), reported as ``p_min``.

    Returns:
        n, the mean difference, its sample sd, p and p_min (NaN where n = 0).
    """
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    d = d[np.isfinite(d)]
    n = int(d.size)
    if n == 0:
        return {"n": 0, "mean_difference": math.nan, "sd_difference": math.nan, "p": math.nan, "p_min": math.nan}
    observed = abs(d.mean())
    if n <= 16:
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=n)))
    else:  # 2ⁿ too many to list: a seeded Monte Carlo sample of them
        signs = np.random.default_rng(0).choice((1.0, -1.0), size=(200_000, n))
    means = np.abs(signs @ d / n)
    p = float(np.mean(means >= observed - 1e-12 * max(observed, 1.0)))
    return {"n": n, "mean_difference": float(d.mean()), "sd_difference": float(d.std(ddof=1)) if n > 1 else math.nan,
            "p": p, "p_min": float(2.0 / 2**n) if n <= 16 else 0.0}


@dataclass
class _Cell:
    """A condition's recorded runs, per participant (what ``viz.curves.write_curves`` plots)."""

    env: str
    learner: str
    label_: str
    per_participant: dict[str, list[dict]] = field(default_factory=dict)
    study: str = "human study"
    feedback_rate: float = math.nan

    @property
    def label(self) -> str:
        return f"{self.learner} ({self.label_})"

    def curve(self, key: str) -> np.ndarray:
        """``(participants, episodes)``: each participant's mean over their recorded runs."""
        rows = []
        for runs in self.per_participant.values():
            values = np.array([[e[key] for e in r["episodes"]] for r in runs], dtype=np.float64)
            rows.append(values.mean(axis=0))
        width = max((len(r) for r in rows), default=0)
        return np.array([np.pad(r, (0, width - len(r)), constant_values=np.nan) for r in rows])

    def per(self, what: Callable[[dict], float]) -> dict[str, float]:
        """Participant → the mean of ``what`` over their recorded runs."""
        return {p: float(np.mean([what(r) for r in runs])) for p, runs in self.per_participant.items()}


def _final(row: dict) -> float:
    returns = np.asarray(row["returns"], dtype=np.float64)
    return float(walking_mean(returns, 3)[-1]) if returns.size else math.nan


def _ms(values: Sequence[float]) -> str:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return "—"
    return f"{v.mean():.1f} ± {v.std(ddof=1):.1f}" if v.size > 1 else f"{v.mean():.1f}"


def _unfinished(out: Path, rows: list[dict]) -> str:
    """The participants whose plan has runs not finished yet, with how many of them are done ("P5 (1 of 4)")."""
    done: dict[str, int] = {}
    for r in rows:
        done[r["participant"]] = done.get(r["participant"], 0) + 1
    parts = []
    for participant in sorted(done):
        try:
            planned = len(json.loads((out / participant / "plan.json").read_text(encoding="utf-8"))["runs"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if done[participant] < planned:
            parts.append(f"{participant} ({done[participant]} of {planned} runs)")
    return ", ".join(parts)


def credit_text(rows: Sequence[dict]) -> str:
    """Which runs had credit assignment: a person's, unless the condition's settings turned it off."""
    person = [r for r in rows if r.get("teacher") == "person"]
    if not person:
        return "Credit assignment: off (only simulated participants, who react without delay)."
    credited = [r for r in person if _credited(r)]
    if not credited:
        return ("Credit assignment: off in every run of a person, as in the paper's study (the protocol's "
                "`credit = false`).")
    return (f"Credit assignment: **on** in {len(credited)} of {plural(len(person), 'run')} of a person (each "
            "correction applied to the state the person reacted to; the protocol's `credit = true` or a condition's "
            "settings); the paper's study had none.")


def _credited(row: dict) -> bool:
    settings = (row.get("condition") or {}).get("settings") or {}
    if row.get("learner") == "coach":
        return settings.get("credit_assignment", 1) != 0 and settings.get("credit_delay", 1) != 0
    if "credit_delay" not in settings and "credit_auto" not in settings:
        return True  # the session's default for a person
    # GPC credits at a delay it is given or at its own estimate (a person's default since credit_auto).
    return settings.get("credit_delay", 0) != 0 or bool(settings.get("credit_auto", False))


def participants_text(out: Path, participants: Sequence[str]) -> str:
    """The participants' age and background in aggregate (never per participant), from ``participants.toml``."""
    facts = load_participants(out)
    if not facts:
        return (f"Age and background: not recorded (`{PARTICIPANTS_FILE}` in the study's folder takes them, "
                "docs/study.md).")
    known = [facts[p] for p in participants if p in facts]
    ages = sorted(f.age for f in known if f.age is not None)
    age = (f"age {ages[0]}–{ages[-1]} (median {float(np.median(ages)):g}; given by {len(ages)} of "
           f"{len(participants)})" if ages else "age not given")
    backgrounds: dict[str, int] = {}
    for f in known:
        if f.background:
            key = f.background.strip().lower()
            backgrounds[key] = backgrounds.get(key, 0) + 1
    given = sum(backgrounds.values())
    background = ("background " + ", ".join(f"{name} ({n})" for name, n in sorted(backgrounds.items()))
                  + f" (given by {given} of {len(participants)})") if backgrounds else "background not given"
    return f"Participants, in aggregate: {age}; {background}."


def report(out: Path, dest: Path | None = None) -> dict[str, Path]:
    """Pool the participants under ``out`` into ``summary.md``, ``runs.csv`` and ``curves.rrd`` (in ``dest``).

    Per condition, over participants (each participant's recorded runs averaged first): the return per episode
    as mean ± sd after the paper's walking mean of 3 (Fig. 10), the final return (that walking mean at the last
    episode), corrections and time taught; and per environment, each pair of learners compared with
    ``paired_test`` over the participants who taught both.
    """
    rows = load_rows(out)
    if not rows:
        raise ValueError(f"{out}: no finished run (expected {out}/<participant>/<run>/run.json)")
    dest = dest or out
    with Outputs() as outputs:  # checked and locked; every file written whole (a full disk: one line, exit 2)
        outputs.folder(dest, "the report's folder", need_bytes=REPORT_BYTES, flag="--out" if dest != out else "")
        return _write_report(out, dest, rows)


REPORT_BYTES = 20_000_000
"""Room a study's report may need: its tables and curves.rrd (a few hundred kB for a study of 20 people)."""


def _write_report(out: Path, dest: Path, rows: list[dict[str, Any]]) -> dict[str, Path]:
    tlx = [k for k, *_ in TLX_SCALES]
    fields = ["study", "participant", "run", "run_id", "env", "learner", "label", "kind", "repeat", "seed",
              "teacher", "episodes", "mean_return", "final_return", "returns", "corrections", "person_corrections",
              "time_taught", *tlx, "tlx_raw", "preference"]
    table = io.StringIO(newline="")
    writer = csv.DictWriter(table, fields, extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        q = r.get("questionnaire") or {}
        writer.writerow({
            **r, "episodes": len(r["episodes"]), "mean_return": f"{np.mean(r['returns']):.4f}",
            "final_return": f"{_final(r):.4f}", "returns": " ".join(f"{x:.4f}" for x in r["returns"]),
            "person_corrections": sum(e["person_corrections"] for e in r["episodes"]),
            "time_taught": f"{r['time_taught']:.2f}", **{k: q.get(k) for k in (*tlx, "tlx_raw", "preference")},
        })
    write_file(dest / "runs.csv", table.getvalue(), "the table")
    cells: dict[tuple[str, str], _Cell] = {}
    for r in rows:
        if r["kind"] != "recorded":
            continue
        cell = cells.setdefault((r["env"], r["learner"]), _Cell(r["env"], r["learner"], r["label"]))
        cell.per_participant.setdefault(r["participant"], []).append(r)
    participants = sorted({r["participant"] for r in rows})
    lines = [f"# {rows[0]['study']}: human-teacher study", "",
             f"{plural(len(participants), 'participant')} ({', '.join(participants)}), "
             f"{plural(len(rows), 'finished run')} ({sum(r['kind'] == 'recorded' for r in rows)} recorded, "
             f"{sum(r['kind'] == 'practice' for r in rows)} practice); teachers: "
             f"{', '.join(sorted({r['teacher'] for r in rows}))}.", "",
             "Every number is over participants (mean ± sample sd), each participant's recorded runs averaged "
             "first. The final return is the walking mean of 3 (the paper's, Sec. V) at the last episode; time "
             "taught counts steps at the protocol's pace (a pilot's too, though it ran faster).", "",
             credit_text(rows), "", participants_text(out, participants), ""]
    unfinished = _unfinished(out, rows)
    if unfinished:
        lines[4:4] = [f"Not finished: {unfinished}; their finished runs are counted.", ""]
    for env in dict.fromkeys(r["env"] for r in rows):
        env_cells = [c for (e, _), c in cells.items() if e == env]
        if not env_cells:
            continue
        lines += [f"## {env}", "", "| learner | shown as | participants | final return | mean return | corrections |"
                  " time taught (s) | raw TLX | preference (1–7) |", "|---|---|---|---|---|---|---|---|---|"]
        for c in env_cells:
            q = c.per(lambda r: (r.get("questionnaire") or {}).get("tlx_raw") or math.nan)
            pref = c.per(lambda r: (r.get("questionnaire") or {}).get("preference") or math.nan)
            lines.append(
                f"| {c.learner} | {c.label_} | {len(c.per_participant)} | {_ms(list(c.per(_final).values()))} | "
                f"{_ms(list(c.per(lambda r: float(np.mean(r['returns']))).values()))} | "
                f"{_ms(list(c.per(lambda r: r['corrections']).values()))} | "
                f"{_ms(list(c.per(lambda r: r['time_taught']).values()))} | {_ms(list(q.values()))} | "
                f"{_ms(list(pref.values()))} |")
        curves = {c.learner: walking_mean(c.curve("return"), 3) for c in env_cells}
        width = max(v.shape[1] for v in curves.values())
        lines += ["", "Return per episode (walking mean of 3; mean ± sd over participants):", "",
                  "| episode | " + " | ".join(curves) + " |", "|---|" + "---|" * len(curves)]
        for t in range(width):
            cols = [_ms(list(v[:, t])) if t < v.shape[1] else "—" for v in curves.values()]
            lines.append(f"| {t + 1} | " + " | ".join(cols) + " |")
        pairs = list(itertools.combinations(env_cells, 2))
        if pairs:
            lines += ["", "Paired comparisons over the participants who taught both (exact sign-flip permutation "
                      "test, two-sided; docs/study.md says why):", "",
                      "| comparison | quantity | n | mean difference | sd | p | smallest possible p |",
                      "|---|---|---|---|---|---|---|"]
            for a, b in pairs:
                for name, what in (("final return", _final), ("corrections", lambda r: r["corrections"])):
                    pa, pb = a.per(what), b.per(what)
                    both = sorted(set(pa) & set(pb))
                    t = paired_test([pa[p] for p in both], [pb[p] for p in both])
                    lines.append(f"| {a.learner} − {b.learner} | {name} | {t['n']} | {t['mean_difference']:.1f} | "
                                 f"{t['sd_difference']:.1f} | {t['p']:.3f} | {t['p_min']:.3f} |")
        lines.append("")
    write_file(dest / "summary.md", "\n".join(lines), "the summary")
    outputs = {"summary": dest / "summary.md", "runs": dest / "runs.csv"}
    if cells:
        from viz.curves import write_curves

        with writing(dest / "curves.rrd", "the curves"):
            outputs["curves"] = write_curves(dest / "curves.rrd", list(cells.values()),
                                             quantities=("return", "corrections"), smooth=3)
    return outputs
