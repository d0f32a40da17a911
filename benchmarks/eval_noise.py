"""How long an evaluation ``gpc reproduce`` needs: the same final policies evaluated from two evaluation seeds.

Every robustness cell at the paper's γ = 5 % and e ∈ {0, 0.2} (each task and learner), on the reproduction's
training seeds (``gpc.app.experiments.FIRST_SEED`` on). Each seed is taught once; its final policy is evaluated
on 50 episodes from the reproduction's evaluation seed (``EVAL_SEED + s``) and on 50 from another (``OTHER_SEED
+ s``). For the first 10, 30 and 50 episodes of each, a cell's mean over its training seeds moves between the two
by |Δ|; that is set against the half-width of the cell's 95 % interval (Student's t over the training seeds, as
``summary.md`` reports it). An evaluation is long enough where |Δ| stays below it.

    python benchmarks/eval_noise.py [--seeds 10] [--preset tuned|paper] [--jobs 2] [--runs FILE.jsonl] [--json]

With ``--runs`` each finished session is appended to that file as it finishes, and a second call with the same
file teaches only the sessions it lacks.
"""

from __future__ import annotations

from gpc._threads import one_blas_thread

one_blas_thread()  # before numpy: parallel processes on 2 cores must not oversubscribe

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor, as_completed  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

LENGTHS = (10, 30, 50)
OTHER_SEED = 900_000
"""The second evaluation's episodes of training seed s start at OTHER_SEED + s (no study uses them)."""


def run_one(job: tuple) -> dict:
    """Teach one seed of one cell as ``gpc reproduce`` does; evaluate the final policy from both seeds."""
    env_name, learner_name, error, seed, preset = job
    from gpc.app import experiments as ex
    from gpc.envs import TASKS, make_env
    from gpc.loop import evaluate
    from teachers.session import oracle_session

    started = time.perf_counter()
    variant = "tuned" if ex.shared(env_name, learner_name) else preset
    result = oracle_session(env_name, learner_name, feedback_rate=0.05, error_rate=error, seed=seed,
                            episodes=TASKS[env_name].episodes, eval_episodes=max(LENGTHS),
                            eval_seed=ex.EVAL_SEED + seed, variant=variant)
    env = make_env(env_name)
    try:
        other = evaluate(env, result.learner, max(LENGTHS), seed=OTHER_SEED + seed)
    finally:
        env.close()
    return {"env": env_name, "learner": learner_name, "error_rate": error, "seed": seed, "preset": preset,
            "first": result.eval_returns.tolist(), "second": other.tolist(),
            "seconds": time.perf_counter() - started}


def half_width(values: np.ndarray) -> float:
    """The half-width of the 95 % Student-t interval of the mean."""
    from scipy import stats

    return float(stats.t.ppf(0.975, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size))


def rows(results: list[dict]) -> list[dict]:
    """Per cell and evaluation length: both means, their difference and the cell's interval."""
    out = []
    cells = sorted({(r["env"], r["learner"], r["error_rate"]) for r in results},
                   key=lambda c: (("pendulum", "cartpole", "lunarlander").index(c[0]),
                                  ("gpc", "gpc-ns", "coach").index(c[1]), c[2]))
    for env, learner, error in cells:
        runs = sorted((r for r in results if (r["env"], r["learner"], r["error_rate"]) == (env, learner, error)),
                      key=lambda r: r["seed"])
        for n in LENGTHS:
            first = np.array([np.mean(r["first"][:n]) for r in runs])
            second = np.array([np.mean(r["second"][:n]) for r in runs])
            width = half_width(first)
            out.append({"env": env, "learner": learner, "error_rate": error, "episodes": n, "seeds": len(runs),
                        "mean_first": float(first.mean()), "mean_second": float(second.mean()),
                        "shift": float(abs(first.mean() - second.mean())), "ci95_half_width": width,
                        "sd_over_seeds": float(first.std(ddof=1)),
                        "policy_shift_sd": float(np.std(first - second, ddof=1)),
                        "within": bool(abs(first.mean() - second.mean()) <= width)})
    return out


def main() -> None:
    from gpc.app import experiments as ex

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--preset", default="tuned", choices=("tuned", "paper"))
    parser.add_argument("--envs", default="pendulum,cartpole,lunarlander")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--runs", type=Path, default=None, help="keep every session here as it finishes (JSONL)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (with every return)")
    args = parser.parse_args()
    seeds = range(ex.FIRST_SEED, ex.FIRST_SEED + args.seeds)
    jobs = [(env, learner, error, seed, args.preset) for env in args.envs.split(",") for learner in ex.LEARNERS
            for error in (0.0, 0.2) for seed in seeds]
    kept = [json.loads(line) for line in args.runs.read_text().splitlines() if line.strip()] \
        if args.runs is not None and args.runs.is_file() else []
    results = [r for r in kept if (r["env"], r["learner"], r["error_rate"], r["seed"], r.get("preset")) in
               {j[:4] + (j[4],) for j in jobs}]
    done = {(r["env"], r["learner"], r["error_rate"], r["seed"]) for r in results}
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_one, job) for job in jobs if job[:4] not in done]
        for future in as_completed(futures):
            result = future.result()
            results.append(result)
            if args.runs is not None:
                with args.runs.open("a") as fh:
                    fh.write(json.dumps(result) + "\n")
    table = rows(results)
    wall = time.perf_counter() - started
    if args.json:
        print(json.dumps({"preset": args.preset, "seeds": [seeds.start, seeds.stop - 1], "eval_seeds":
                          [ex.EVAL_SEED, OTHER_SEED], "wall_seconds": wall, "rows": table, "runs": results}))
        return
    print(f"preset {args.preset}, training seeds {seeds.start}–{seeds.stop - 1}, evaluation seeds "
          f"{ex.EVAL_SEED} + s and {OTHER_SEED} + s; {wall / 60:.1f} min")
    print("| cell | episodes | mean (seed A) | mean (seed B) | |Δ| | 95 % CI half-width | within |")
    print("|---|---|---|---|---|---|---|")
    for r in table:
        print(f"| {r['env']}, {r['learner']}, e={r['error_rate']:g} | {r['episodes']} | {r['mean_first']:.1f} | "
              f"{r['mean_second']:.1f} | {r['shift']:.1f} | {r['ci95_half_width']:.1f} | "
              f"{'yes' if r['within'] else 'no'} |")
    for n in LENGTHS:
        at = [r for r in table if r["episodes"] == n]
        worst = max((r["shift"] / r["ci95_half_width"] for r in at if r["ci95_half_width"] > 0), default=0.0)
        print(f"{n} episodes: {sum(r['within'] for r in at)} of {len(at)} cells within their interval; largest "
              f"|Δ| / half-width {worst:.2f}")


if __name__ == "__main__":
    main()
