"""Draw docs/reproduce-curves.png: return per episode of GPC, GPC-NS and COACH (γ = 5 %), from a reproduction.

    gpc reproduce robustness --seeds 5 --out OUT && python docs/make_curves_figure.py OUT
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

from gpc.app import studies as ex
from viz.curves import write_curves
from viz.screenshots import capture


def main() -> None:
    out = Path(sys.argv[1])
    results = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    cells = [c for c in ex.summarize_runs(results)
             if c.study == "robustness" and c.feedback_rate == 0.05 and c.error_rate in (0.0, 0.2)]
    for cell in cells:  # one plot per (env, error rate): relabel so that the grouping follows the error rate
        cell.study = f"e={cell.error_rate:g}"
    with tempfile.TemporaryDirectory() as tmp:
        path = write_curves(Path(tmp) / "curves.rrd", cells, quantities=("return",), bands=False)
        shots = capture(path, Path(tmp) / "shots", window_size="1500x620", timeline="episode")
        target = Path(__file__).with_name("reproduce-curves.png")
        shutil.copy(shots["dashboard"], target)
    print(target)


if __name__ == "__main__":
    main()
