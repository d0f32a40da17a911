"""The reproduction's numbers in the README and docs/reproduction.md are the recorded run's, the record is of this
code's claims and protocol, no table prints "nan", and the paper is cited by its own numbering everywhere."""

import importlib.util
import json
import re
from pathlib import Path

import pytest

from gpc.app import experiments as ex
from gpc.app.experiments.claims import CLAIMS, VALUE_TOLERANCE

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "docs" / "reproduction-summary.json"


def generator():
    spec = importlib.util.spec_from_file_location("make_reproduction_section", ROOT / "docs" /
                                                  "make_reproduction_section.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_and_docs_are_generated_from_the_recorded_run():
    assert generator().stale() == [], ("regenerate them: python docs/make_reproduction_section.py "
                                       "docs/reproduction-summary.json (or from a new run's summary.json)")


def test_the_recorded_run_is_of_the_current_claims_presets_and_protocol():
    summary = json.loads(RECORD.read_text(encoding="utf-8"))
    assert list(summary["presets"]) == list(ex.PRESETS)  # both columns
    for entry in summary["presets"].values():
        recorded = [(c["id"], c["quote"], c["section"], c.get("note", "")) for c in entry["claims"]]
        assert recorded == [(c.id, c.quote, c.section, c.note) for c in CLAIMS], "a claim changed: rerun"
        for claim, found in zip(CLAIMS, entry["claims"], strict=True):
            if found["status"] != "not evaluated":
                assert len(found["tests"]) == len(claim.comparisons), claim.id
    seeds = summary["seeds"]
    assert seeds["eval_episodes"] == [ex.EVAL_EPISODES] and seeds["out_of_sample"]
    assert seeds["training"].startswith(f"{ex.FIRST_SEED}–") and summary["value_tolerance"] == VALUE_TOLERANCE
    ns = summary["preset_info"][0]["gpc_ns_tuned"]
    assert ns == {env: not ex.shared(env, "gpc-ns") for env in ns}, "GPC-NS's presets changed since the run"


def test_no_table_prints_nan():
    gen = generator()
    summary = json.loads(RECORD.read_text(encoding="utf-8"))
    texts = [gen.readme_section(summary), *gen.blocks(summary).values(),
             (ROOT / "docs" / "reproduction.md").read_text(encoding="utf-8")]
    for text in texts:
        assert not re.search(r"\bnan\b", text, re.I), text[:200]


# ------------------------------------------------------------------------------------------ the paper's numbering
# Sections as the paper's source numbers them (\section, \subsection, \subsubsection), with words one of which the
# lines around a citation must contain; figures in the order of their captions in the source.
SECTIONS = {
    "I": (), "II": (), "II-A": ("coach",), "II-A.1": ("coach", "policy"), "II-A.2": ("coach", "human"),
    "II-B": ("gaussian", "gp"), "III": ("gpc",), "III-A": ("model",), "III-B": ("scal", "σ_m", "weight"),
    "III-C": ("uncertain",), "III-C.1": ("learning rate", "alr"), "III-C.2": ("active",),
    "III-C.3": ("sparsif",), "IV": ("experiment",), "IV-A": ("oracle", "reproduce", "simulated"),
    "IV-A.1": ("γ", "rate", "error", "δ", "dead-zone", "robust"), "IV-A.2": ("active", "al", "query"),
    "IV-A.3": ("ablation", "alr"), "IV-B": ("human", "person", "participant", "study", "people"),
    "V": ("walking mean", "claim", "result", "curve"), "V-A": ("pendulum", "cart", "lunar", "robust", "coach"),
    "V-B": ("ablation", "alr", "active", "learning rate"), "V-C": ("human", "person", "teacher", "people"),
    "VI": ("conclusion", "outperform", "drastic"),
}
FIGURES = {1: ("schematic",), 2: ("uncertain",), 3: ("snapshot",), 4: ("domain", "environment"),
           5: ("pendulum", "return", "curve"), 6: ("learning rate", "learning-rate", "instance"),
           7: ("cart", "return", "curve"),
           8: ("lunar", "return", "curve"), 9: ("ablation", "active", "al"),
           10: ("human", "study", "participant", "report")}


def _cited_files() -> list[Path]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs").glob("*.toml"))]
    return files + [p for folder in ("gpc", "teachers", "viz", "docs", "benchmarks")
                    for p in sorted((ROOT / folder).rglob("*.py"))]


def test_sections_and_figures_are_the_paper_s_own():
    section = re.compile(r"\bSecs?\. ?([IVX]+(?:-[A-D](?:\.\d)?)?)")
    figure = re.compile(r"\bFigs?\. ?(\d+)((?:(?:, | and )\d+)*)")
    seen_figures = set()
    for path in _cited_files():
        lines = path.read_text(encoding="utf-8").splitlines()
        for n, line in enumerate(lines):
            context = " ".join(lines[max(0, n - 5):n + 3]).lower()
            where = f"{path.relative_to(ROOT)}:{n + 1}"
            for match in section.finditer(line):
                name = match.group(1)
                assert name in SECTIONS, f"{where} cites Sec. {name}, which the paper does not have: {line.strip()}"
                words = SECTIONS[name]
                assert not words or any(w in context for w in words), f"{where}: Sec. {name} is not that"
            for match in figure.finditer(line):
                numbers = [int(match.group(1)), *map(int, re.findall(r"\d+", match.group(2)))]
                for number in numbers:
                    seen_figures.add(number)
                    assert number in FIGURES, f"{where} cites Fig. {number}: the paper has 10"
                    assert any(w in context for w in FIGURES[number]), f"{where}: Fig. {number} is not that"
    assert {5, 6, 7, 8, 9, 10} <= seen_figures


@pytest.mark.parametrize("claim", CLAIMS, ids=[c.id for c in CLAIMS])
def test_each_claim_cites_the_section_and_figure_of_its_cells(claim):
    parts = [p.strip() for p in re.split(r"[,;]", claim.section)]
    assert all(p in SECTIONS or re.fullmatch(r"Fig\. \d+", p) for p in parts), claim.section
    figures = {int(p.split()[1]) for p in parts if p.startswith("Fig.")}
    envs = {cell[1] for cell in claim.cells()}
    studies = {cell[0] for cell in claim.cells()}
    expected = set()
    if "active-learning" in studies:
        expected.add(9)
    elif "learning-rate" in studies:
        expected.add(6)
    elif envs:
        expected |= {{"pendulum": 5, "cartpole": 7, "lunarlander": 8}[env] for env in envs}
    if claim.section.startswith("VI"):
        assert not figures  # the conclusion cites no figure
    elif claim.cannot:
        assert figures == {10}
    elif claim.kind == "value":  # a number the paper gives in its text, without a figure
        assert not figures
    else:
        assert figures == expected, (claim.id, figures, expected)
