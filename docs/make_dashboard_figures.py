"""The README's dashboard pictures, from real sessions through the command line and the headless viewer.

    python docs/make_dashboard_figures.py [--out docs]

1. ``dashboard.png``: Pendulum taught by the oracle for 15 episodes (γ = 0.2), the whole viewer at the end.
2. ``dashboard-lunarlander-early.png`` and ``dashboard-lunarlander.png``: Lunar Lander taught for 30 episodes
   (γ = 0.2), at a fifth of the session and at its end: the maps change as teaching goes on.
3. ``colour-scales.png``: one map of each kind with its colour bar, from the Lunar Lander session.

PNGs are stored with 256 colours (Pillow's quantizer), a quarter of the size.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image

from viz.screenshots import capture


def teach(env: str, episodes: int, path: Path) -> None:
    subprocess.run([sys.executable, "-m", "gpc", "teach", env, "--episodes", str(episodes), "--feedback-rate", "0.2",
                    "--save", str(path), "--viewer", "none", "--quiet"], check=True, stdout=subprocess.DEVNULL)


def small(src: Path, dst: Path) -> None:
    Image.open(src).convert("RGB").quantize(256).save(dst, optimize=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        teach("pendulum", 15, tmp / "pendulum.rrd")
        shots = capture(tmp / "pendulum.rrd", tmp / "p")
        small(shots["dashboard"], args.out / "dashboard.png")
        teach("lunarlander", 30, tmp / "lunar.rrd")
        early = capture(tmp / "lunar.rrd", tmp / "early", at=0.2)
        small(early["dashboard"], args.out / "dashboard-lunarlander-early.png")
        late = capture(tmp / "lunar.rrd", tmp / "late")
        small(late["dashboard"], args.out / "dashboard-lunarlander.png")
        kinds = ["policy-P-s", "policy-uncertainty", "human-model-sigma", "learning-rate", "sigma_h-s-a"]
        tiles = [Image.open(late[next(n for n in late if n.startswith(k) and n.endswith("main-engine"))])
                 for k in kinds]
        width, height = tiles[0].size
        sheet = Image.new("RGB", (width * 3, height * 2), (30, 30, 30))
        for i, tile in enumerate(tiles):
            sheet.paste(tile.convert("RGB"), ((i % 3) * width, (i // 3) * height))
        sheet.quantize(256).save(args.out / "colour-scales.png", optimize=True)
    for name in ("dashboard.png", "dashboard-lunarlander-early.png", "dashboard-lunarlander.png", "colour-scales.png"):
        print(args.out / name)


if __name__ == "__main__":
    main()
