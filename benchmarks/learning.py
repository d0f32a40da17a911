"""Learning targets: teach with an oracle, then evaluate the final policy without feedback.

Every cell: 3 training seeds; each final policy is evaluated on 10 fresh seeds; the cell's value is the
mean over training seeds of the evaluation mean. Runs cells in parallel processes with one BLAS thread each.

    python benchmarks/learning.py [--seeds 3] [--first-seed 0] [--variant tuned|paper] [--jobs 2] [--json]
"""

from __future__ import annotations

from gpc._threads import one_blas_thread

one_blas_thread()  # before numpy: parallel processes on 2 cores must not oversubscribe

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

import numpy as np  # noqa: E402

# (env, learner, feedback rate, error rate, episodes, target, kind): kind "mean" is a mean-return floor,
# "all" means every seed must reach the target.
CELLS = [
    ("pendulum", "gpc", 0.2, 0.0, 20, -150.0, "mean"),
    ("pendulum", "gpc", 0.05, 0.2, 30, -300.0, "mean"),
    ("cartpole", "gpc", 0.05, 0.2, 10, 200.0, "all"),
    ("lunarlander", "gpc", 0.2, 0.0, 50, 230.0, "mean"),
    ("lunarlander", "gpc", 0.2, 0.2, 50, 120.0, "mean"),
    ("lunarlander", "gpc", 0.05, 0.0, 50, 150.0, "mean"),
]


def run_one(args: tuple) -> dict:
    """Teach one seed of one cell and evaluate the result."""
    env_name, learner_name, rate, error, episodes, seed, variant, overrides = args
    from gpc.app.studies import oracle_session

    result = oracle_session(env_name, learner_name, feedback_rate=rate, error_rate=error, seed=seed,
                            episodes=episodes, eval_episodes=10, eval_seed=1_000 + seed, variant=variant,
                            overrides=overrides)
    returns = result.eval_returns
    return {
        "env": env_name, "learner": learner_name, "rate": rate, "error": error, "episodes": episodes,
        "seed": seed, "eval_mean": float(returns.mean()), "eval_min": float(returns.min()),
        "corrections": int(sum(int(e.corrections.sum()) for e in result.history.episodes)),
        "dictionary": result.learner.dictionary_size(), "seconds": result.seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=0, help="training seeds are first-seed, first-seed + 1, …")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--variant", default="tuned", choices=("tuned", "paper"))
    parser.add_argument("--only", default="", help="run only cells whose env matches this name")
    parser.add_argument("--set", default="{}", help="JSON of config overrides applied to every cell")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args()
    overrides = json.loads(args.set)
    cells = [c for c in CELLS if not args.only or c[0] == args.only]
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(*c[:5], seed, args.variant, overrides) for c in cells for seed in seeds]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(run_one, jobs))
    rows = []
    for env_name, learner, rate, error, episodes, target, kind in cells:
        runs = [r for r in results if (r["env"], r["rate"], r["error"]) == (env_name, rate, error)]
        means = np.array([r["eval_mean"] for r in runs])
        value = float(means.mean())
        met = bool(np.all(np.array([r["eval_min"] for r in runs]) >= target)) if kind == "all" else value >= target
        rows.append({
            "env": env_name, "learner": learner, "feedback_rate": rate, "error_rate": error,
            "episodes": episodes, "eval_return": round(value, 1), "per_seed": [round(float(m), 1) for m in means],
            "target": target, "met": met,
            "corrections": round(float(np.mean([r["corrections"] for r in runs])), 1),
            "seconds": round(float(np.mean([r["seconds"] for r in runs])), 1),
        })
    if args.json:
        print(json.dumps({"variant": args.variant, "rows": rows}))
        return
    print(f"| env | γ | e | episodes | eval return (mean of {args.seeds} seeds) | per seed | target | met | "
          "corrections | s/run |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        target = f"{'all ≥' if r['target'] == 200 and r['env'] == 'cartpole' else '≥'} {r['target']:g}"
        print(f"| {r['env']} | {r['feedback_rate']} | {r['error_rate']} | {r['episodes']} | {r['eval_return']} | "
              f"{r['per_seed']} | {target} | {'yes' if r['met'] else 'no'} | {r['corrections']} | {r['seconds']} |")


if __name__ == "__main__":
    main()
