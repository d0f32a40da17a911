"""Sweeps on Ray against the process pool, and whether `gpc tune` finds settings that meet the learning targets.

(a) a 36-run ``gpc reproduce robustness --envs pendulum --seeds 2`` sweep, on the process pool and on a local
    Ray of the same CPUs, each from an empty folder (the Ray start included), ``--repeats`` times: the Ray
    sweep's wall time over the pool's, target ≤ 1.3; and every run's result is checked to be the same.
(b) ``gpc tune pendulum --from paper --feedback-rate 0.05 --error-rate 0.2 --episodes 30 --trials 60``; the best
    settings are then taught on training seeds 100–109 (which the search never saw) and evaluated as
    ``benchmarks/learning.py`` does: target a mean ≥ −300.
(c) ``gpc tune cartpole --from paper --feedback-rate 0.05 --error-rate 0.2 --episodes 10 --trials 60``, checked the
    same way: target 200 on each of the 10 seeds.

    python benchmarks/tune.py [--part a|b|c|all] [--seeds K] [--trials 60] [--backend local|ray] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

# (part, env, feedback rate, error rate, episodes, target, kind) as in benchmarks/learning.py's CELLS.
SEARCHES = {
    "b": ("pendulum", 0.05, 0.2, 30, -300.0, "mean"),
    "c": ("cartpole", 0.05, 0.2, 10, 200.0, "all"),
}
CHECK_SEEDS = range(100, 110)


def gpc(*args: str, cwd: Path | None = None) -> tuple[float, subprocess.CompletedProcess]:
    """Run ``gpc ARGS`` and time it (wall clock)."""
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "gpc", *args], capture_output=True, text=True, cwd=cwd)
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"gpc {' '.join(args)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return seconds, done


def sweep_part(out: Path, repeats: int, jobs: int) -> dict:
    """(a): the same 36-run sweep on the pool and on a local Ray, alternating, from empty folders."""
    from gpc.app.experiments import load_results

    args = ["reproduce", "robustness", "--envs", "pendulum", "--seeds", "2", "--jobs", str(jobs)]
    times: dict[str, list[float]] = {"local": [], "ray": []}
    identical = True
    for i in range(repeats):
        found = {}
        for backend in ("local", "ray"):
            folder = out / f"sweep-{backend}-{i}"
            seconds, _ = gpc(*args, "--backend", backend, "--out", str(folder))
            times[backend].append(seconds)
            found[backend] = {k: json.dumps({f: v for f, v in r.items() if f != "seconds"}, sort_keys=True)
                              for k, r in load_results(folder).items()}
        identical &= len(found["local"]) == 36 and found["local"] == found["ray"]
    ratio = [r / p for r, p in zip(times["ray"], times["local"], strict=True)]
    return {"runs": 36, "jobs": jobs, "local_s": times["local"], "ray_s": times["ray"], "ratio": ratio,
            "ratio_mean": float(np.mean(ratio)), "met": float(np.mean(ratio)) <= 1.3, "identical": identical}


def check_one(job: tuple) -> dict:
    """Teach one training seed with a preset file's settings and evaluate as benchmarks/learning.py does."""
    env, rate, error, episodes, seed, preset = job
    from learning import run_one

    from gpc.presets import load_preset_file

    presets = load_preset_file(preset)
    return run_one((env, "gpc", rate, error, episodes, seed, presets.base, presets.overrides(env, "gpc")))


def search_part(part: str, out: Path, seeds: int, trials: int, backend: str, jobs: int) -> dict:
    """(b) or (c): search, then check the best settings on training seeds 100–109."""
    env, rate, error, episodes, target, kind = SEARCHES[part]
    folder = out / f"tune-{env}"
    seconds, done = gpc("tune", env, "--from", "paper", "--feedback-rate", str(rate), "--error-rate", str(error),
                        "--episodes", str(episodes), "--seeds", str(seeds), "--trials", str(trials), "--backend",
                        backend, "--out", str(folder))
    records = [json.loads(line) for line in (folder / "trials.jsonl").read_text().splitlines()]
    complete = [r for r in records if r["state"] == "complete"]
    best = max(complete, key=lambda r: r["objective"])
    work = [(env, rate, error, episodes, seed, str(folder / "best.toml")) for seed in CHECK_SEEDS]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        checked = list(pool.map(check_one, work))
    means = np.array([r["eval_mean"] for r in checked])
    met = bool(np.all(np.array([r["eval_min"] for r in checked]) >= target)) if kind == "all" else \
        float(means.mean()) >= target
    return {"env": env, "feedback_rate": rate, "error_rate": error, "episodes": episodes, "trials": len(records),
            "pruned": len(records) - len(complete), "search_seeds": seeds, "search_s": round(seconds, 1),
            "search_best": round(best["objective"], 1), "check_seeds": f"{CHECK_SEEDS.start}–{CHECK_SEEDS.stop - 1}",
            "check_mean": round(float(means.mean()), 1), "check_sd": round(float(means.std(ddof=1)), 1),
            "check_min": round(float(means.min()), 1), "check_per_seed": [round(float(m), 1) for m in means],
            "target": f"{'all ≥' if kind == 'all' else 'mean ≥'} {target:g}", "met": met,
            "preset": str(folder / "best.toml")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", default="all", choices=("a", "b", "c", "all"))
    parser.add_argument("--repeats", type=int, default=2, help="(a): how many times each sweep runs")
    parser.add_argument("--seeds", type=int, default=10, help="(b), (c): training seeds per trial (0 … K−1)")
    parser.add_argument("--trials", type=int, default=60)
    parser.add_argument("--backend", default="local", choices=("local", "ray"), help="(b), (c): the search's")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, default=Path("recordings") / f"bench-tune-{time.strftime('%H%M%S')}")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    parts = ("a", "b", "c") if args.part == "all" else (args.part,)
    report: dict = {}
    if "a" in parts:
        a = report["a"] = sweep_part(args.out, args.repeats, args.jobs)
        print(f"(a) 36-run sweep on {a['jobs']} CPUs: pool {', '.join(f'{t:.1f}' for t in a['local_s'])} s, "
              f"local Ray {', '.join(f'{t:.1f}' for t in a['ray_s'])} s; Ray/pool "
              f"{', '.join(f'{r:.2f}' for r in a['ratio'])} (mean {a['ratio_mean']:.2f}, target ≤ 1.3: "
              f"{'met' if a['met'] else 'not met'}); identical runs: {a['identical']}")
    for part in ("b", "c"):
        if part in parts:
            r = report[part] = search_part(part, args.out, args.seeds, args.trials, args.backend, args.jobs)
            print(f"({part}) {r['env']} γ={r['feedback_rate']} e={r['error_rate']} {r['episodes']} episodes: "
                  f"{r['trials']} trials ({r['pruned']} pruned, {r['search_seeds']} seeds each, {r['search_s']} s), "
                  f"best {r['search_best']} on the search's seeds; seeds {r['check_seeds']}: "
                  f"{r['check_mean']} ± {r['check_sd']} (worst {r['check_min']}) {r['check_per_seed']}, "
                  f"target {r['target']}: {'met' if r['met'] else 'not met'}")
    (args.out / "bench-tune.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out / 'bench-tune.json'}")


if __name__ == "__main__":
    main()
