"""Learning targets: teach with an oracle, then evaluate the final policy without feedback.

Every cell: 10 training seeds, 100–109 by default (seeds no search has seen: ``gpc tune`` trains on 0 … K−1 and
evaluates on seeds from 2 000 000); each final policy is evaluated on 10 fresh seeds; the cell's value is the
mean over training seeds of the evaluation mean, and the table gives every seed's value beside it. Runs cells in
parallel processes with one BLAS thread each.

    python benchmarks/learning.py [--seeds 10] [--first-seed 100] [--variant tuned|paper] [--preset FILE]
                                  [--jobs 2] [--json]
    python benchmarks/learning.py --delay    # teachers that react late: GPC finding the delay itself, and naive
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

# Teachers that react late (teachers.models): (env, feedback rate, budget, --teacher-model spec, target, kind).
# The budget is ("episodes", N) or ("steps", N): ten minutes of a person at 15 steps/s are 9000 steps. Each cell
# runs with GPC that finds the delay itself (credit_auto, the preset's credit_action and credit_lead) and with the
# naive GPC (credit off) beside it; only the former has a target. Nobody tells the learner the teacher's delay.
DELAY_CELLS = [
    ("pendulum", 0.2, ("episodes", 20), "delay=0.2", -200.0, "mean"),
    ("cartpole", 0.05, ("episodes", 10), "delay=0.4,jitter=0.15", 190.0, "all"),
    ("lunarlander", 0.2, ("episodes", 50), "delay=0.3", 250.0, "mean"),
    ("lunarlander", 0.2, ("episodes", 50), "delay=0.4,jitter=0.15", 230.0, "mean"),
    ("lunarlander", 0.2, ("steps", 9000), "human", 200.0, "mean"),
]
DELAY_EVAL_EPISODES = 30


def run_delayed(args: tuple) -> dict:
    """Teach one seed of one delay cell with a modelled teacher, with or without credit assignment; evaluate."""
    env_name, rate, budget, spec, credit, seed, variant, overrides = args
    import time

    from gpc.envs import make_env
    from gpc.loop import evaluate, teach
    from gpc.registry import make_learner
    from teachers import ModelledTeacher, OracleTeacher
    from teachers.spec import parse_teacher_model

    env = make_env(env_name)
    try:
        fps = float(env.metadata["render_fps"])
        settings = dict(overrides)
        if credit:
            from gpc.app.registry import auto_credit

            settings.update(auto_credit(fps))  # as gpc teach gives it: 0.3 s assumed until the estimate has 5 episodes
        learner = make_learner("gpc", env, variant=variant, **settings)
        oracle = OracleTeacher.for_env(env_name, env, feedback_rate=rate, seed=seed)
        teacher = ModelledTeacher(oracle, parse_teacher_model(spec), fps=fps, seed=seed)
        started = time.perf_counter()
        kind, n = budget
        history = (teach(env, learner, teacher, n, seed=seed) if kind == "episodes"
                   else teach(env, learner, teacher, None, seed=seed, total_steps=n))
        returns = evaluate(env, learner, DELAY_EVAL_EPISODES, seed=1_000 + seed)
    finally:
        env.close()
    found = getattr(learner, "delay_estimate", None)
    return {
        "env": env_name, "spec": spec, "credit": credit, "seed": seed, "eval_mean": float(returns.mean()),
        "eval_min": float(returns.min()), "steps": int(sum(e.steps for e in history.episodes)),
        "episodes": len(history.episodes), "corrections": int(sum(int(e.corrections.sum()) for e in history.episodes)),
        "estimate": None if found is None else found.steps, "seconds": time.perf_counter() - started,
    }


def delay_rows(cells: list, seeds: range, setting, jobs: int) -> list[dict]:
    """Every delay cell, credit-assigned and naive, over the training seeds (``setting(env, learner)``)."""
    work = [(*c[:4], credit, seed, *setting(c[0], "gpc")) for c in cells for credit in (True, False)
            for seed in seeds]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        results = list(pool.map(run_delayed, work))
    rows = []
    for env_name, rate, budget, spec, target, kind in cells:
        for credit in (True, False):
            runs = [r for r in results if (r["env"], r["spec"], r["credit"]) == (env_name, spec, credit)]
            means = np.array([r["eval_mean"] for r in runs])
            value = float(means.mean())
            met = (bool(np.all(np.array([r["eval_min"] for r in runs]) >= target)) if kind == "all"
                   else value >= target)
            rows.append({
                "env": env_name, "learner": "gpc, credit at its own estimate" if credit else "gpc, naive",
                "feedback_rate": rate, "teacher_model": spec, "budget": f"{budget[1]} {budget[0]}",
                "eval_return": round(value, 1), "sd": round(float(means.std(ddof=1)), 1) if means.size > 1 else None,
                "worst": round(float(means.min()), 1), "per_seed": [round(float(m), 1) for m in means],
                "target": f"{'all ≥' if kind == 'all' else '≥'} {target:g}" if credit else "",
                "met": ("yes" if met else "no") if credit else "",
                "corrections": round(float(np.mean([r["corrections"] for r in runs])), 1),
                "steps": round(float(np.mean([r["steps"] for r in runs]))),
                "estimates": [r["estimate"] for r in runs] if credit else [],
            })
    return rows


def run_one(args: tuple) -> dict:
    """Teach one seed of one cell and evaluate the result."""
    env_name, learner_name, rate, error, episodes, seed, variant, overrides = args
    from teachers.session import oracle_session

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
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=100,
                        help="training seeds are first-seed, first-seed + 1, … (default 100–109)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--variant", default="tuned", choices=("tuned", "paper"))
    parser.add_argument("--only", default="", help="run only cells whose env matches this name")
    parser.add_argument("--set", default="{}", help="JSON of config overrides applied to every cell")
    parser.add_argument("--preset", default=None, metavar="FILE",
                        help="a preset file (as gpc tune writes it): its settings for the cells it names, on top of "
                             "its base variant (--set still applies on top)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--delay", action="store_true",
                        help="run the cells of teachers that react late (GPC estimating the delay, and naive GPC) "
                             "instead of the others")
    args = parser.parse_args()
    overrides = json.loads(args.set)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    presets = None
    if args.preset:
        from gpc.presets import load_preset_file

        presets = load_preset_file(args.preset)

    def setting(env_name: str, learner: str) -> tuple[str, dict]:
        """The variant and overrides of one cell: the preset file's where it names the cell, then --set."""
        if presets is None or not presets.overrides(env_name, learner):
            return args.variant, overrides
        return presets.base, {**presets.overrides(env_name, learner), **overrides}

    if args.delay:
        delayed = [c for c in DELAY_CELLS if not args.only or c[0] == args.only]
        rows = delay_rows(delayed, seeds, setting, args.jobs)
        if args.json:
            print(json.dumps({"variant": args.variant, "delay_rows": rows}))
            return
        print(f"| env | γ | teacher model | budget | learner | eval return over seeds {seeds.start}–{seeds.stop - 1} "
              f"(mean ± sd, worst; {DELAY_EVAL_EPISODES} episodes each) | target | met | delay estimates (steps) |")
        print("|---|---|---|---|---|---|---|---|---|")
        for r in rows:
            estimates = ", ".join(f"{e:g}" for e in r["estimates"] if e is not None)
            print(f"| {r['env']} | {r['feedback_rate']} | {r['teacher_model']} | {r['budget']} | {r['learner']} | "
                  f"{r['eval_return']} ± {r['sd']} ({r['worst']}) | {r['target']} | {r['met']} | {estimates} |")
        return
    cells = [c for c in CELLS if not args.only or c[0] == args.only]
    jobs = [(*c[:5], seed, *setting(c[0], c[1])) for c in cells for seed in seeds]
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
            "sd": round(float(means.std(ddof=1)), 1) if means.size > 1 else None, "worst": round(float(means.min()), 1),
            "target": target, "met": met,
            "corrections": round(float(np.mean([r["corrections"] for r in runs])), 1),
            "seconds": round(float(np.mean([r["seconds"] for r in runs])), 1),
        })
    if args.json:
        print(json.dumps({"variant": args.variant, "preset": args.preset, "seeds": list(seeds), "rows": rows}))
        return
    print(f"| env | γ | e | episodes | eval return (mean ± sd over seeds {seeds.start}–{seeds.stop - 1}) | worst seed "
          "| per seed | target | met | corrections | s/run |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        target = f"{'all ≥' if r['target'] == 200 and r['env'] == 'cartpole' else '≥'} {r['target']:g}"
        print(f"| {r['env']} | {r['feedback_rate']} | {r['error_rate']} | {r['episodes']} | {r['eval_return']} ± "
              f"{r['sd']} | {r['worst']} | {r['per_seed']} | {target} | {'yes' if r['met'] else 'no'} | "
              f"{r['corrections']} | {r['seconds']} |")


if __name__ == "__main__":
    main()
