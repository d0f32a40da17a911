"""How well the learner finds a teacher's reaction delay by itself (``credit_auto``, ``gpc.credit``).

Simulated teachers with known delays (``teachers.models.Delay``, fixed and spread) teach credit-assigned GPC with
``credit_auto`` on the three tasks; the learner's estimate is read after its 30th and 100th correction and at the
session's end, and compared with the teacher's mean delay in steps (at the env's frame rate, which the sessions
run at). Each session's own seed; nothing here was tuned on the seeds it reports (100 onwards by default).

    python benchmarks/delay_estimate.py [--seeds 5] [--first-seed 100] [--jobs 2] [--json]
"""

from __future__ import annotations

from gpc._threads import one_blas_thread

one_blas_thread()  # before numpy: parallel processes on 2 cores must not oversubscribe

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

import numpy as np  # noqa: E402

# (env, feedback rate, episodes): the teachers study's γ and lengths.
TASKS = [("pendulum", 0.2, 30), ("cartpole", 0.05, 20), ("lunarlander", 0.2, 50)]
# (mean s, sd s): TAMER's 0.2–0.6 s window, fixed and spread.
DELAYS = [(0.2, 0.0), (0.4, 0.0), (0.6, 0.0), (0.3, 0.1), (0.4, 0.15)]
MARKS = (30, 100)


def run(job: tuple) -> dict:
    """One session: the estimate after each mark's correction and at the end, against the truth in steps."""
    env_name, rate, episodes, mean, sd, seed = job
    from gpc.envs import make_env
    from gpc.loop import Observer, teach
    from gpc.registry import make_learner
    from teachers import Delay, ModelledTeacher, OracleTeacher

    env = make_env(env_name)
    fps = float(env.metadata["render_fps"])
    from gpc.app.registry import auto_credit

    learner = make_learner("gpc", env, **auto_credit(fps))
    teacher = ModelledTeacher(OracleTeacher.for_env(env_name, env, feedback_rate=rate, seed=seed), [Delay(mean, sd)],
                              fps=fps, seed=seed)
    seen: dict[int, float | None] = {}

    class Marks(Observer):
        corrections = 0

        def on_step(self, event):  # noqa: D102
            if event.update is not None:
                self.corrections += 1
                if self.corrections in MARKS:
                    found = learner.delay_estimate
                    seen[self.corrections] = None if found is None else found.steps

    teach(env, learner, teacher, episodes, seed=seed, observers=[Marks()])
    env.close()
    found = learner.delay_estimate
    return {"env": env_name, "mean": mean, "sd": sd, "seed": seed, "truth": mean * fps,
            "marks": {str(m): seen.get(m) for m in MARKS}, "end": None if found is None else found.steps,
            "corrections": len(teacher.delays)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args()
    jobs = [(*task, *delay, seed) for task in TASKS for delay in DELAYS
            for seed in range(args.first_seed, args.first_seed + args.seeds)]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(run, jobs))
    rows = []
    for env_name, _, _ in TASKS:
        for mean, sd in DELAYS:
            runs = [r for r in results if (r["env"], r["mean"], r["sd"]) == (env_name, mean, sd)]
            row = {"env": env_name, "delay": f"{mean:g} s" + (f" ± {sd:g}" if sd else ""),
                   "truth_steps": runs[0]["truth"]}
            for mark in [*map(str, MARKS), "end"]:
                found = [r["end"] if mark == "end" else r["marks"][mark] for r in runs]
                known = [f for f in found if f is not None]
                errors = np.abs(np.array(known) - runs[0]["truth"]) if known else np.array([])
                row[mark] = {"within_2": int(np.sum(errors <= 2)), "reached": len(known), "of": len(runs),
                             "median_error": float(np.median(errors)) if known else None,
                             "estimates": found}
            rows.append(row)
    if args.json:
        print(json.dumps({"seeds": [args.first_seed, args.first_seed + args.seeds - 1], "rows": rows}))
        return
    print("| env | delay | truth (steps) | after 30 corrections: within ±2 (median error) | after 100 | at the end |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        cells = []
        for mark in ("30", "100", "end"):
            c = r[mark]
            if not c["reached"]:
                cells.append(f"— (no session reached {mark})")
                continue
            cells.append(f"{c['within_2']} of {c['reached']}" + ("" if c["reached"] == c["of"] else
                                                                 f" (of {c['of']} sessions)")
                         + f" ({c['median_error']:g})")
        print(f"| {r['env']} | {r['delay']} | {r['truth_steps']:g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
