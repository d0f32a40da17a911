"""The README's section on the paper's claims and the tables of docs/reproduction.md, from a run's ``summary.json``.

    gpc reproduce all --out OUT
    python docs/make_reproduction_section.py OUT/summary.json      # writes the three files below
    python docs/make_reproduction_section.py --check               # exit 1 if README or docs are stale

The run's ``summary.json`` is kept as ``docs/reproduction-summary.json`` (the record the numbers come from); the
README's part between its ``<!-- reproduction:begin -->`` and ``<!-- reproduction:end -->`` markers and every
``<!-- generated:NAME -->`` … ``<!-- end:NAME -->`` block of ``docs/reproduction.md`` are rewritten from it, and
``tests/test_docs.py`` fails when they are not what this script makes of it. One row per claim, a verdict per preset
(Table II's values and the tuned presets); a claim holds only when every comparison under it does.
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from gpc.app.experiments.report import (
    ablation_lines,
    claim_lines,
    counts,
    presets_text,
    seeds_text,
    study_lines,
)

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOC = ROOT / "docs" / "reproduction.md"
RECORD = ROOT / "docs" / "reproduction-summary.json"
BEGIN, END = "<!-- reproduction:begin -->", "<!-- reproduction:end -->"


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _n(value: Any, like: float | None = None) -> str:
    """A number at one precision per scale: returns with one decimal, rates with three or four ("–" if none)."""
    if not _finite(value):
        return "–"
    scale = max(abs(value), abs(like)) if _finite(like) else abs(value)
    text = f"{value:.4f}" if scale < 0.1 else f"{value:.3f}" if scale < 10 else f"{value:.1f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text


def _p(value: Any) -> str:
    if not _finite(value):
        return "–"
    return "< 0.001" if value < 0.001 else f"{value:.3f}"


def _short(text: str, limit: int = 90) -> str:
    return text if len(text) <= limit else text[: limit - 1].rstrip() + "…"


def short_evidence(test: Mapping[str, Any]) -> str:
    """One comparison in a few numbers: its mark, the values compared and p."""
    mark = "✓" if test.get("passed") else "✗"
    if "loss_a" in test:
        numbers = f"losses {_n(test['loss_a'], test['loss_b'])} vs {_n(test['loss_b'], test['loss_a'])}"
    elif "tolerance" in test:
        numbers = f"{_n(test['mean_a'])} vs the paper's {_n(test['value'])} ({_n(test.get('ratio'))}×)"
    elif test.get("test", "").startswith("paired"):
        numbers = f"{_n(test['mean_a'])} vs untaught {_n(test['mean_b'])}, gain {_n(test['difference'])}"
    elif "mean_b" in test:
        numbers = f"{_n(test['mean_a'], test['mean_b'])} vs {_n(test['mean_b'], test['mean_a'])}"
    elif "mean_a" in test:
        numbers = f"{_n(test['mean_a'])} vs {_n(test['value'])}"
    else:
        numbers = test.get("note", "")
    return f"{mark} {numbers}, p {_p(test.get('p'))}"


def _labels(summary: Mapping[str, Any]) -> dict[str, str]:
    return {p["name"]: p["label"] for p in summary["preset_info"]}


def _by_column(summary: Mapping[str, Any], key: str = "claims") -> dict[str, list[dict]]:
    return {name: entry[key] for name, entry in summary["presets"].items() if key in entry}


def tally(summary: Mapping[str, Any]) -> str:
    """"Table II: 5 held, … ; tuned: …"."""
    labels = _labels(summary)
    return "; ".join(f"{labels[name]}: {counts(found)}" for name, found in _by_column(summary).items())


def readme_table(summary: Mapping[str, Any]) -> list[str]:
    """The README's table: a row per claim, its section, and per preset the verdict with each comparison's numbers."""
    labels = _labels(summary)
    columns = _by_column(summary)
    out = ["| claim | section | " + " | ".join(labels[n] for n in columns) + " |",
           "|---|---|" + "---|" * len(columns)]
    for claims in zip(*columns.values(), strict=True):
        first = claims[0]
        cells = []
        for claim in claims:
            if claim["status"] == "not evaluated":
                cells.append(f"not evaluated: {claim['reason']}")
                continue
            cells.append(f"**{claim['status']}**<br>" + "<br>".join(short_evidence(t) for t in claim["tests"]))
        quote = _short(first["quote"]).replace("|", "/")
        note = f" ({first['note']})" if first.get("note") else ""
        out.append(f"| “{quote}”{note} | {first['section']}{_tasks(claims)} | " + " | ".join(cells) + " |")
    return out


TASK_NAMES = {"pendulum": "Pendulum", "cartpole": "Cart-Pole", "lunarlander": "Lunar Lander"}


def _tasks(claims: Sequence[Mapping[str, Any]]) -> str:
    """The tasks a claim's comparisons are on, for the section column (the short numbers do not name them)."""
    said = " ".join(t.get("comparison", "") for c in claims for t in c.get("tests", []))
    found = [name for env, name in TASK_NAMES.items() if env in said]
    return f" ({', '.join(found)})" if found else ""


def readme_section(summary: Mapping[str, Any]) -> str:
    """What stands between the README's markers."""
    seeds = summary["seeds"]
    wall = f", in **{summary['wall_minutes']:.1f} min** on the 2-core machine" if summary.get("wall_minutes") else ""
    lines = [
        f"`gpc reproduce all` ({seeds['per_cell']} seeds per cell; {summary['sessions']} sessions, each "
        f"followed by a no-feedback evaluation on {' or '.join(str(n) for n in seeds['eval_episodes'])} episodes"
        f"{wall}) runs the paper's oracle studies and tests each claim of its Sec. V and of its conclusion (Sec. VI) "
        "under Table II's values and under the tuned presets, one verdict column each "
        "(`gpc/app/experiments/claims.py`): one-sided Welch's t tests (with Mann–Whitney U and bootstrap 95 % "
        "intervals), equivalence tests (two one-sided tests) for \"similar\" and for the numbers the paper reports "
        f"(within ±{summary['value_tolerance']:.0%} of them), with stated margins (Pendulum ±100, Cart-Pole ±20, "
        "Lunar Lander ±40), and bootstrap tests for how much each learner loses at higher error rates. A tie is not a "
        "win, and a claim whose cells are missing or have fewer than 3 seeds is reported as not evaluated. "
        f"Training seeds {seeds['training']}"
        + (", apart from every seed the presets were searched, hand-tuned or checked on" if seeds["out_of_sample"]
           else " (**they overlap the presets' tuning seeds**)")
        + ". The table is generated from the run's `summary.json` (kept as `docs/reproduction-summary.json`) by "
        "`docs/make_reproduction_section.py`; docs/reproduction.md has every comparison's test, interval and effect "
        "size, the cells, the ablation's learning rates and how long an evaluation must be.",
        "",
        presets_text(summary["preset_info"]),
        "",
        f"{tally(summary)} (α = {summary['alpha']}; at least {summary['min_seeds']} seeds per cell).",
        "",
        *readme_table(summary),
    ]
    return "\n".join(lines)


def finals_table(summary: Mapping[str, Any]) -> list[str]:
    """The robustness study's final returns: a row per task, learner, γ and e, a column per preset."""
    labels = _labels(summary)
    names = list(labels)
    rows: dict[tuple, dict[str, dict]] = {}
    for c in summary["cells"]:
        if c["study"] != "robustness":
            continue
        key = (c["env"], c["learner"] if c["case"] != "untaught" else "untaught", c["feedback_rate"], c["error_rate"])
        for name in names:
            if c["preset"] == name or (c["shared"] and name not in rows.get(key, {})):
                rows.setdefault(key, {})[name] = c
    out = ["| task | learner | γ | e | " + " | ".join(f"{labels[n]}: final return, mean ± sd [95 % CI]" for n in names)
           + " |", "|---|---|---|---|" + "---|" * len(names)]
    for (env, learner, rate, error), per in rows.items():
        cells = []
        for name in names:
            c = per.get(name)
            if c is None:
                cells.append("–")
                continue
            ci = c["final_ci95"]
            cells.append(f"{_n(c['final_mean'], 10)} ± {_n(c['final_sd'], 10)} [{_n(ci[0], 10)}, {_n(ci[1], 10)}]"
                         + (" (shared)" if c["shared"] and len(names) > 1 else ""))
        what = "untaught policy" if learner == "untaught" else learner
        out.append(f"| {env} | {what} | {'–' if learner == 'untaught' else f'{rate:g}'} | "
                   f"{'–' if learner == 'untaught' else f'{error:g}'} | " + " | ".join(cells) + " |")
    return out


def alr_text(summary: Mapping[str, Any]) -> str:
    """The mean ALR beside the paper's, in words."""
    labels = _labels(summary)
    parts = []
    for name in labels:
        rows = {r["case"]: r for r in summary["ablation"] if r["preset"] == name and r["case"] in ("i", "iii")}
        if not rows:
            continue
        said = []
        for case, r in rows.items():
            if _finite(r["mean_rate"]) and _finite(r["paper"]):
                said.append(f"{case} {_n(r['mean_rate'])} ({r['mean_rate'] / r['paper']:.1f}× the paper's "
                            f"{r['paper']}; σ² form {_n(r['variance_rate'])}, "
                            f"{r['variance_rate'] / r['paper']:.2f}×)")
        if said:
            parts.append(f"under {labels[name]}: " + ", ".join(said))
    return ("The mean learning rate over the corrections, " + "; ".join(parts) + ".") if parts else \
        "The run has no ablation."


def blocks(summary: Mapping[str, Any]) -> dict[str, str]:
    """Every generated block of docs/reproduction.md, by name."""
    labels = _labels(summary)
    wall = f" in {summary['wall_minutes']:.1f} min" if summary.get("wall_minutes") else ""
    study = {s: [c for c in summary["cells"] if c["study"] == s] for s in ("learning-rate", "active-learning")}
    return {
        "run": "\n".join([
            f"The run these numbers come from: `gpc reproduce all` with its defaults, {summary['sessions']} sessions"
            f"{wall} on the 2-core machine. {seeds_text(summary['seeds'])}", "",
            presets_text(summary["preset_info"]), "", f"{tally(summary)}."]),
        "claims": "\n".join(claim_lines(_by_column(summary), labels)),
        "finals": "\n".join(finals_table(summary)),
        "learning-rate": "\n".join(study_lines(study["learning-rate"], labels)) if study["learning-rate"] else "–",
        "ablation": "\n".join([*study_lines(study["active-learning"], labels), "",
                               *ablation_lines(summary["ablation"], labels)]) if study["active-learning"] else "–",
        "alr": alr_text(summary),
    }


def replace_block(text: str, begin: str, end: str, content: str, where: str) -> str:
    """``text`` with what stands between ``begin`` and ``end`` replaced by ``content``."""
    pattern = re.compile(re.escape(begin) + r"\n(?:.*?\n)?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise SystemExit(f"{where} has no {begin} … {end} block")
    return pattern.sub(lambda _: f"{begin}\n{content}\n{end}", text, count=1)


def render(summary: Mapping[str, Any], readme: str, doc: str) -> tuple[str, str]:
    """The README and docs/reproduction.md as they should read for ``summary``."""
    readme = replace_block(readme, BEGIN, END, readme_section(summary), "README.md")
    for name, content in blocks(summary).items():
        doc = replace_block(doc, f"<!-- generated:{name} -->", f"<!-- end:{name} -->", content,
                            "docs/reproduction.md")
    return readme, doc


def stale(record: Path = RECORD) -> list[str]:
    """The files that differ from what ``record`` makes of them (empty: both up to date)."""
    summary = json.loads(record.read_text(encoding="utf-8"))
    readme, doc = render(summary, README.read_text(encoding="utf-8"), DOC.read_text(encoding="utf-8"))
    return [str(path.relative_to(ROOT)) for path, text in ((README, readme), (DOC, doc))
            if path.read_text(encoding="utf-8") != text]


def main(argv: Sequence[str]) -> int:
    if argv[:1] == ["--check"]:
        behind = stale()
        if behind:
            print(f"stale: {', '.join(behind)} (run python docs/make_reproduction_section.py {RECORD.name})")
            return 1
        return 0
    if len(argv) != 1:
        print(__doc__)
        return 2
    source = Path(argv[0])
    summary = json.loads(source.read_text(encoding="utf-8"))
    if source.resolve() != RECORD.resolve():
        RECORD.write_text(json.dumps(summary, ensure_ascii=False, separators=(",", ":")) + "\n", encoding="utf-8")
    readme, doc = render(summary, README.read_text(encoding="utf-8"), DOC.read_text(encoding="utf-8"))
    README.write_text(readme, encoding="utf-8")
    DOC.write_text(doc, encoding="utf-8")
    print(f"wrote {RECORD.relative_to(ROOT)}, README.md and docs/reproduction.md from {source}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
