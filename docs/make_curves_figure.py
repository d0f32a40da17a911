"""Draw the reproduction's figures from a ``gpc reproduce`` output folder, with the paper's walking mean of 3.

    gpc reproduce robustness --out OUT && python docs/make_curves_figure.py OUT
    gpc reproduce learning-rate --out OUT && python docs/make_curves_figure.py OUT --figure learning-rate

``returns`` (docs/reproduce-curves.png): return per episode of GPC, GPC-NS and COACH (γ = 5 %, e = 0 and 20 %),
as Figs. 5, 7 and 8. ``learning-rate`` (docs/reproduce-learning-rate.png): Fig. 6, the normalised learning rate
per feedback instance of GPC, GPC-NS and COACH on Pendulum at e = 0 and 20 %.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from gpc.app import experiments as ex
from viz.curves import write_curves
from viz.screenshots import capture


def main() -> None:
    """Read OUT/runs, draw the chosen figure into docs/."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="a gpc reproduce output folder")
    parser.add_argument("--figure", choices=("returns", "learning-rate"), default="returns")
    parser.add_argument("--smooth", type=int, default=3, help="walking-mean window (1: off; the paper's is 3)")
    args = parser.parse_args()
    results = [json.loads(p.read_text()) for p in (args.out / "runs").glob("*.json")]
    cells = ex.curve_cells(ex.summarize_runs(results))  # each preset's curve named apart
    if args.figure == "returns":
        cells = [c for c in cells if c.study == "robustness" and c.feedback_rate == 0.05 and c.error_rate in (0.0, 0.2)]
        quantity, name = "return", "reproduce-curves.png"
    else:
        cells = [c for c in cells if c.study == "learning-rate"]
        quantity, name = "instance_rate", "reproduce-learning-rate.png"
    if not cells:
        raise SystemExit(f"{args.out} has no runs for the {args.figure} figure: run the study first")
    for cell in cells:  # one plot per (env, error rate): relabel so that the grouping follows the error rate
        cell.study = f"e={cell.error_rate:g}"
    with tempfile.TemporaryDirectory() as tmp:
        path = write_curves(Path(tmp) / "curves.rrd", cells, quantities=(quantity,), bands=False, smooth=args.smooth)
        timeline = "instance" if quantity == "instance_rate" else "episode"
        shots = capture(path, Path(tmp) / "shots", window_size="1500x620", timeline=timeline)
        target = Path(__file__).with_name(name)
        shutil.copy(shots["dashboard"], target)
    print(target)


if __name__ == "__main__":
    main()
