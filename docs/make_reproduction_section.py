"""The README's table of the paper's claims, from a reproduction's ``summary.json``.

    python docs/make_reproduction_section.py recordings/reproduce-.../summary.json

One row per claim: its section, the verdict, and the comparisons behind it with their numbers (each test's
mean ± sd, difference and p); a claim holds only when every comparison under it does.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _short(text: str, limit: int = 90) -> str:
    return text if len(text) <= limit else text[: limit - 1].rstrip() + "…"


def _n(value: float, like: float | None = None) -> str:
    """Numbers at one precision per scale: returns with one decimal, rates with three (a mean and its sd at
    the precision of the larger of the two)."""
    scale = abs(value) if like is None else max(abs(value), abs(like))
    return f"{value:.3f}" if scale < 10 else f"{value:.1f}"


def _p(value: float | None) -> str:
    if value is None:
        return "–"
    return "< 0.001" if value < 0.001 else f"{value:.3f}"


def rows(summary: dict) -> list[str]:
    out = ["| claim | section | verdict | evidence |", "|---|---|---|---|"]
    for claim in summary["claims"]:
        if claim["status"] == "not evaluated":
            evidence = claim["reason"]
        else:
            parts = []
            for test in claim["tests"]:
                mark = "✓" if test.get("passed") else "✗"
                sd_a = test.get("sd_a")
                numbers = (f"{_n(test['mean_a'], sd_a)} ± {_n(sd_a, test['mean_a'])}" if sd_a is not None
                           else _n(test.get("mean_a", float("nan"))))
                if test.get("mean_b") is not None:
                    sd_b = test.get("sd_b")
                    numbers += (f" vs {_n(test['mean_b'], sd_b)} ± {_n(sd_b, test['mean_b'])}" if sd_b
                                else f" vs {_n(test['mean_b'])}")
                parts.append(f"{mark} {_short(test['comparison'], 120)}: {numbers}, p {_p(test.get('p'))}")
            evidence = "<br>".join(parts)
        out.append(f"| “{_short(claim['quote'])}” | {claim['section']} | **{claim['status']}** | {evidence} |")
    return out


def main() -> None:
    summary = json.loads(Path(sys.argv[1]).read_text())
    counts = {s: sum(c["status"] == s for c in summary["claims"]) for s in ("held", "not held", "not evaluated")}
    print(f"{counts['held']} held, {counts['not held']} not held, {counts['not evaluated']} not evaluated "
          f"(one-sided tests at α = {summary['alpha']}; at least {summary['min_seeds']} seeds per cell).\n")
    print("\n".join(rows(summary)))


if __name__ == "__main__":
    main()
