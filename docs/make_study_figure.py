"""The README's picture of a pilot study's report curves (docs/study-report-curves.png), from a real pilot.

    python docs/make_study_figure.py [--out docs]

Four simulated participants (the oracle, γ = 0.1) teach Pendulum to GPC and to COACH, 12 episodes per run (no
practice runs, two recorded runs each), through `gpc study run --teacher oracle`; `gpc study report` pools them
into curves.rrd (return and corrections per episode, walking mean of 3, ±1 sd over participants), and the
headless viewer shows it. The PNG is stored with 256 colours (Pillow's quantizer).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image

from viz.screenshots import capture

PROTOCOL = """
[study]
name = "pilot"
seed = 0
practice_runs = 0
recorded_runs = 2
episodes = 12
questionnaire = false
feedback_rate = 0.1
error_rate = 0.0

[[condition]]
env = "pendulum"
learner = "gpc"

[[condition]]
env = "pendulum"
learner = "coach"
"""


def gpc(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "gpc", *args], check=True, stdout=subprocess.DEVNULL)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "pilot.toml").write_text(PROTOCOL)
        for participant in ("P1", "P2", "P3", "P4"):
            gpc("study", "run", str(tmp / "pilot.toml"), "--participant", participant, "--out", str(tmp / "runs"),
                "--teacher", "oracle", "--viewer", "none", "--no-record", "--no-questionnaire")
        gpc("study", "report", str(tmp / "runs"), "--out", str(tmp / "report"))
        shots = capture(tmp / "report" / "curves.rrd", tmp / "shots", timeline="episode")
        target = args.out / "study-report-curves.png"
        Image.open(shots["dashboard"]).convert("RGB").quantize(256).save(target, optimize=True)
    print(target)


if __name__ == "__main__":
    main()
