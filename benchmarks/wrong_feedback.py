"""What limits the Cart-Pole learning cell: how often a seed reaches 200 as the share of wrong feedback grows.

Each row teaches the tuned Cart-Pole preset with the oracle (γ = 0.05) on many training seeds, evaluates each
final policy without feedback on 10 fresh seeds (as ``benchmarks/learning.py`` does) and counts the seeds whose
every evaluation episode reaches 200. Beside it, for the seeds that reach 200 and for those that do not: the
corrections they received, the fraction of them that pointed away from the reference's action (the oracle's
erroneous feedback), and how many of their first 10 corrections did.

    python benchmarks/wrong_feedback.py [--first-seed 200] [--seeds 60] [--jobs 2] [--set JSON] [--json]

``--set '{"policy_noise": 0.001}'`` teaches with Table II's noise level (0.01·√c_p) instead of the preset's
√c_p, for the comparison in the README.
"""

from __future__ import annotations

from gpc._threads import one_blas_thread

one_blas_thread()  # before numpy: parallel processes on 2 cores must not oversubscribe

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

import numpy as np  # noqa: E402

# (error rate, episodes): the learning cell (0.2, 10) between the error-free teacher and longer sessions.
ROWS = [(0.0, 10), (0.1, 10), (0.2, 10), (0.2, 20), (0.2, 30)]


def run_one(args: tuple[float, int, int, dict]) -> tuple[bool, int, int, int]:
    """Teach one seed; (every evaluation episode at 200, corrections, wrong ones, wrong among the first 10)."""
    error, episodes, seed, overrides = args
    import gpc
    from gpc.loop import Observer, StepEvent, evaluate, teach
    from teachers import REFERENCES, OracleTeacher

    reference = REFERENCES["cartpole"]

    class Count(Observer):
        def __init__(self) -> None:
            self.wrong: list[bool] = []

        def on_step(self, event: StepEvent) -> None:
            if event.h[0] != 0:
                self.wrong.append(bool(np.sign(reference(event.state)[0] - event.action.action[0]) != event.h[0]))

    env = gpc.make_env("cartpole")
    try:
        learner = gpc.make_learner("gpc", env, **overrides)
        teacher = OracleTeacher.for_env("cartpole", env, feedback_rate=0.05, error_rate=error, seed=seed)
        count = Count()
        teach(env, learner, teacher, episodes, seed=seed, observers=[count])
        returns = evaluate(env, learner, 10, seed=1_000 + seed)
    finally:
        env.close()
    return bool(returns.min() >= 200), len(count.wrong), sum(count.wrong), sum(count.wrong[:10])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--first-seed", type=int, default=200, help="the first training seed (default 200)")
    parser.add_argument("--seeds", type=int, default=60, help="training seeds per row (default 60)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--set", default="{}", metavar="JSON", help="config overrides on top of the tuned preset")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args()
    overrides = json.loads(args.set)
    if not isinstance(overrides, dict):
        parser.error(f"--set takes a JSON object of settings, e.g. '{{\"policy_noise\": 0.001}}'; got {args.set!r}")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    work = [(error, episodes, seed, overrides) for error, episodes in ROWS for seed in seeds]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(run_one, work, chunksize=4))
    rows = []
    for r, (error, episodes) in enumerate(ROWS):
        part = np.array(results[r * len(seeds):(r + 1) * len(seeds)], dtype=float)
        ok = part[:, 0] == 1

        def mean(values: np.ndarray) -> float | None:
            return round(float(values.mean()), 2) if values.size else None

        rows.append({
            "error_rate": error, "episodes": episodes, "seeds": len(seeds), "at_200": int(ok.sum()),
            "corrections": [mean(part[ok, 1]), mean(part[~ok, 1])],
            "wrong_fraction": [mean(part[ok, 2] / np.maximum(part[ok, 1], 1)),
                               mean(part[~ok, 2] / np.maximum(part[~ok, 1], 1))],
            "wrong_in_first_10": [mean(part[ok, 3]), mean(part[~ok, 3])],
        })
    if args.json:
        print(json.dumps({"first_seed": args.first_seed, "overrides": overrides, "rows": rows}))
        return
    with_set = f" with {args.set}" if overrides else ""
    print(f"Cart-Pole, tuned preset{with_set}, oracle γ 0.05, training seeds {seeds.start}–{seeds.stop - 1}"
          " (reaching 200 / not):")
    print("| e | episodes | seeds at 200 | corrections | wrong fraction | wrong of the first 10 |")
    print("|---|---|---|---|---|---|")

    def pair(values: list) -> str:
        return " / ".join("–" if v is None else f"{v:g}" for v in values)

    for row in rows:
        print(f"| {row['error_rate']:g} | {row['episodes']} | {row['at_200']} of {row['seeds']} | "
              f"{pair(row['corrections'])} | {pair(row['wrong_fraction'])} | {pair(row['wrong_in_first_10'])} |")


if __name__ == "__main__":
    main()
