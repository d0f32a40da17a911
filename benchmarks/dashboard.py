"""What the dashboard costs, as ratios against the same work without it, measured in one run.

1. An oracle Pendulum session (30 episodes, γ = 0.2) recorded to a file by the dashboard worker, as
   ``gpc teach`` records it, vs. the same session with no recording (both warmed up): the ratio of the medians
   of five alternating runs (the recorded session includes waiting for the worker to finish), and the file's size.
2. Lunar Lander paced at 50 steps/s with N-point policy dictionaries (reference flights), oracle γ = 0.2,
   recorded vs. not: the step intervals' p99, the longest, and how many exceed 30 ms.
3. Refreshing the maps of one action dimension after a correction at N = 1000: the tracked grids' update
   plus reading the maps, against predicting the same maps from scratch.

    python benchmarks/dashboard.py [--json] [--lunar-points 300/300,1000/1000,3000/5000] [--lunar-steps 1500]
"""

from __future__ import annotations

from gpc._threads import one_blas_thread

one_blas_thread()

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import gpc  # noqa: E402
from gpc.envs import ENVS  # noqa: E402
from gpc.gp import OnlineGP  # noqa: E402
from teachers import REFERENCES, OracleTeacher  # noqa: E402
from viz import LearnerMaps  # noqa: E402
from viz.worker import BackgroundDashboard, DashboardOptions  # noqa: E402


def recording(spec: gpc.EnvSpec, path: Path, live: bool = False) -> BackgroundDashboard:
    """The dashboard worker as ``gpc teach`` starts it for the oracle, recording to ``path`` only."""
    every = 10 if spec.name == "lunarlander" else 6  # gpc teach's default: 5 frames per simulated second
    return BackgroundDashboard(spec, DashboardOptions(save=path, frame_every=every, live=live))


def pendulum_session(record: Path | None, episodes: int = 30) -> float:
    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    teacher = OracleTeacher.for_env("pendulum", env, feedback_rate=0.2, seed=0)
    observers = [recording(ENVS["pendulum"], record)] if record else []
    started = time.perf_counter()
    gpc.teach(env, learner, teacher, episodes, seed=0, observers=observers)
    elapsed = time.perf_counter() - started
    env.close()
    return elapsed


def filled_lunar_learner(points: int, human_points: int = 0) -> gpc.GPC:
    """A learner whose policy dictionaries hold ``points`` states of reference flights with the reference's
    actions, and whose human models hold ``human_points`` (state, action) pairs near them."""
    env = gpc.make_env("lunarlander")
    learner = gpc.make_learner("gpc", env)
    states, actions = [], []
    seed = 0
    while len(states) < max(points, human_points):
        state, _ = env.reset(seed=seed)
        done = False
        while not done and len(states) < max(points, human_points):
            action = REFERENCES["lunarlander"](state)
            states.append(state.astype(np.float64))
            actions.append(action)
            state, _, terminated, truncated, _ = env.step(action.astype(np.float32))
            done = terminated or truncated
        seed += 1
    env.close()
    S, A = np.array(states), np.array(actions)
    cfg = learner.config
    learner.policies = tuple(
        OnlineGP.from_data(learner.policies[j].kernel, cfg.policy_noise, S[:points], A[:points, j],
                           max_size=max(cfg.max_policy_points, points))
        for j in range(2)
    )
    if human_points:
        rng = np.random.default_rng(0)
        learner.human_models = tuple(
            OnlineGP.from_data(learner.human_models[j].kernel, cfg.human_noise,
                               np.column_stack([S[:human_points], A[:human_points, j]
                                                + rng.normal(scale=0.2, size=human_points)]),
                               rng.choice([-1.0, 1.0], human_points), max_size=max(cfg.max_human_points, human_points))
            for j in range(2)
        )
    return learner


def lunar_paced(points: int, human_points: int, steps: int, dashboard: bool, tmp: Path) -> dict:
    """A Lunar Lander session paced at 50 steps/s, with or without the recording worker: its step intervals,
    the maps' latency after a correction and the peak resident memory of both processes."""
    env = gpc.make_env("lunarlander")
    learner = filled_lunar_learner(points, human_points)
    teacher = OracleTeacher.for_env("lunarlander", env, feedback_rate=0.2, seed=0)
    stats = tmp / "stats.json"
    observers = [BackgroundDashboard(ENVS["lunarlander"], DashboardOptions(
        save=tmp / "lunar.rrd", frame_every=1, map_every=1, live=True, stats_out=stats))] if dashboard else []
    sampler = _PssSampler(observers[0] if observers else None)
    sampler.start()
    history = gpc.teach(env, learner, teacher, 50, seed=0, observers=observers, stop=_after(steps), fps=50)
    sampler.stop()
    env.close()
    ms = np.asarray(history.step_intervals) * 1e3
    out = {"p50_ms": round(float(np.percentile(ms, 50)), 1), "p99_ms": round(float(np.percentile(ms, 99)), 1),
           "max_ms": round(float(ms.max()), 1), "over_30ms": int(np.sum(ms > 30)), "intervals": int(ms.size),
           "peak_rss_mb": round((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                                 + resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024, 0),
           "peak_pss_mb": round(sampler.peak_mb, 0)}
    if dashboard:
        latency = np.asarray(json.loads(stats.read_text())["map_latency_s"]) * 1e3
        out["map_latency_ms_median"] = round(float(np.median(latency)), 1) if latency.size else None
    return out


class _PssSampler:
    """The peak of the session's proportional set size (this process's and the worker's), sampled every 0.2 s.

    Resident sizes count the pages a forked worker shares with the loop's process twice; the proportional
    size counts each physical page once, which is what the machine has to hold.
    """

    def __init__(self, observer: object | None) -> None:
        import threading

        self.observer = observer
        self.peak_mb = 0.0
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._sample()
        self._done.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._done.wait(0.2):
            self._sample()

    def _sample(self) -> None:
        pids = ["self"]
        process = getattr(self.observer, "_process", None)
        if process is not None and process.pid is not None:
            pids.append(str(process.pid))
        total = 0.0
        for pid in pids:
            try:
                text = Path(f"/proc/{pid}/smaps_rollup").read_text()
            except OSError:
                continue
            total += next(int(line.split()[1]) for line in text.splitlines() if line.startswith("Pss:")) / 1024
        self.peak_mb = max(self.peak_mb, total)


def _after(steps: int):
    count = iter(range(steps + 1))
    return lambda: next(count, steps) >= steps - 1


def map_refresh_ms(points: int, repeats: int = 21) -> tuple[float, float, float]:
    rng = np.random.default_rng(0)
    learner = gpc.make_learner("gpc", "pendulum")
    S = np.column_stack([np.cos(th := rng.uniform(-np.pi, np.pi, points)), np.sin(th), rng.uniform(-8, 8, points)])
    A = rng.uniform(-2, 2, points)
    cfg = learner.config
    learner.policies = (OnlineGP.from_data(learner.policies[0].kernel, cfg.policy_noise, S, A),)
    Z = np.column_stack([S, A])
    learner.human_models = (OnlineGP.from_data(learner.human_models[0].kernel, cfg.human_noise, Z,
                                               rng.choice([-1.0, 1.0], points)),)
    maps = LearnerMaps(learner, ENVS["pendulum"], size=64)
    maps.frames(force_human=True)
    tracked, scratch = [], []
    for _ in range(repeats):
        s = S[rng.integers(points)] + rng.normal(scale=0.05, size=3)
        act = learner.act(s)
        started = time.perf_counter()
        learner.correct(s, act.action, np.array([1]))
        maps.frames()
        tracked.append(time.perf_counter() - started)
    # the same correction without any tracked grid, to isolate what the maps add
    maps.close()
    bare = []
    for _ in range(repeats):
        s = S[rng.integers(points)] + rng.normal(scale=0.05, size=3)
        act = learner.act(s)
        started = time.perf_counter()
        learner.correct(s, act.action, np.array([1]))
        bare.append(time.perf_counter() - started)
    for _ in range(3):
        started = time.perf_counter()
        mean, std = learner.predict_policy(maps.grid.states)
        learner.predict_human_std(maps.grid.states, mean)
        scratch.append(time.perf_counter() - started)
    return (1e3 * (np.median(tracked) - np.median(bare)), 1e3 * np.median(scratch), 1e3 * maps.human_seconds)


def _pairs(text: str) -> list[tuple[int, int]]:
    return [tuple(int(x) for x in pair.split("/")) for pair in text.split(",")]


def _in_fresh_process(points: int, human: int, steps: int, recorded: bool) -> dict:
    """One paced session in a process of its own, so that its peak memory is its own."""
    run = subprocess.run([sys.executable, __file__, "--one", f"{points},{human},{steps},{int(recorded)}"],
                         capture_output=True, text=True, check=True)
    return json.loads(run.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--lunar-points", type=_pairs, default=[(300, 300), (1000, 1000), (3000, 5000)],
                        help="policy/human-model dictionary sizes, e.g. 300/300,1000/1000,3000/5000 (the maps' "
                             "latency target is at 1000)")
    parser.add_argument("--lunar-steps", type=int, default=1500)
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)  # one paced session, in a fresh process
    args = parser.parse_args()
    if args.one:
        points, human, steps, recorded = (int(x) for x in args.one.split(","))
        with tempfile.TemporaryDirectory() as tmp:
            print(json.dumps(lunar_paced(points, human, steps, bool(recorded), Path(tmp))))
        return
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # Warm up both (numba, imports, the recording stream; the plain session's first runs are slower too,
        # and with only the recorded one warmed the ratio came out 1.2-1.35 where it is 1.7-1.8).
        pendulum_session(tmp / "warmup.rrd", 2)
        pendulum_session(None, 2)
        # Alternate the two and take medians: on a shared 2-core machine single runs vary by ±30 %.
        plains, recordeds = [], []
        for _ in range(5):
            plains.append(pendulum_session(None))
            recordeds.append(pendulum_session(tmp / "pendulum.rrd"))
        plain, recorded = float(np.median(plains)), float(np.median(recordeds))
        size_mb = (tmp / "pendulum.rrd").stat().st_size / 1e6
        lunar = {}
        for points, human in args.lunar_points:
            lunar[f"{points}/{human}"] = {
                mode: _in_fresh_process(points, human, args.lunar_steps, mode == "recorded")
                for mode in ("plain", "recorded")
            }
    refresh_ms, scratch_ms, human_ms = map_refresh_ms(1000)
    result = {
        "pendulum_plain_s": round(plain, 2), "pendulum_recorded_s": round(recorded, 2),
        "pendulum_ratio": round(recorded / plain, 2), "pendulum_rrd_mb": round(size_mb, 1),
        "lunar_paced_50_steps_per_s": lunar,
        "map_refresh_ms_one_action_N1000": round(refresh_ms, 2), "map_from_scratch_ms_N1000": round(scratch_ms, 1),
        "human_map_recompute_ms_N1000": round(human_ms, 1),
    }
    if args.json:
        print(json.dumps(result))
        return
    print("| measurement | value | target |")
    print("|---|---|---|")
    print(f"| pendulum, 30 episodes: recorded / not recorded | {result['pendulum_ratio']}× "
          f"({recorded:.1f} s / {plain:.1f} s) | ≤ 1.5× |")
    print(f"| pendulum recording size | {size_mb:.1f} MB | ≤ 50 MB |")
    for points, pair in lunar.items():
        p, r = pair["plain"], pair["recorded"]
        print(f"| lunar lander at 50 steps/s, {points}-point dictionaries: p99 / longest / intervals > 30 ms, "
              f"recorded vs not | {r['p99_ms']} / {r['max_ms']} / {r['over_30ms']} vs {p['p99_ms']} / "
              f"{p['max_ms']} / {p['over_30ms']} (of {r['intervals']}) | p99 within 3 ms, none > 60 ms |")
        print(f"| … maps' latency after a correction (median) | {r['map_latency_ms_median']} ms | ≤ 250 ms |")
        print(f"| … peak resident memory, recorded / not | {r['peak_rss_mb'] / p['peak_rss_mb']:.2f}× "
              f"({r['peak_rss_mb']:.0f} / {p['peak_rss_mb']:.0f} MB) | ≤ 1.3× |")
        print(f"| … peak proportional memory (each shared page once), recorded / not | "
              f"{r['peak_pss_mb'] / p['peak_pss_mb']:.2f}× ({r['peak_pss_mb']:.0f} / {p['peak_pss_mb']:.0f} MB) "
              f"| ≤ 1.3× |")
    print(f"| map refresh after a correction, one action, N = 1000 (tracked) | {refresh_ms:.2f} ms "
          f"(from scratch: {scratch_ms:.0f} ms) | ≤ 5 ms |")
    print(f"| σ_h(s, P(s)) map refresh (the points whose P(s) moved solved again), N = 1000 | {human_ms:.1f} ms | — |")


if __name__ == "__main__":
    main()
