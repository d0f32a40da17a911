"""What the dashboard costs, as ratios against the same work without it, measured in one run.

1. An oracle Pendulum session (30 episodes, γ = 0.2, unpaced) recorded to a file by the dashboard worker, as
   ``gpc teach`` records it, vs. the same session with no recording (both warmed up): the ratio of the medians of
   five alternating runs (the recorded session includes waiting for the worker to finish), ``--pendulum-runs``
   times, and the file's size.
2. Lunar Lander paced in real time (oracle γ = 0.2) with N-point policy dictionaries (reference flights) and
   human models, recorded vs. not, each session in a process of its own, alternated ``--runs`` times: what a
   person sees (how late each action reaches the environment: p50, p99, the latest; the intervals between steps),
   the peak proportional memory (Pss) of both processes, the maps' latency after a correction, and how long the
   loop's ``act`` and ``correct`` took.
3. Refreshing the maps of one action dimension after a correction at N = 1000: the tracked grids' update plus
   reading the maps, against predicting the same maps from scratch.

The machine's load average is printed with every session: on a shared machine timings are not results.

    python benchmarks/dashboard.py [--json] [--runs 3] [--pendulum-runs 5]
        [--lunar 300/300@50,1000/1000@50,3000/5000@15,3000/5000@50] [--lunar-seconds 30]
"""

from __future__ import annotations

from gpc._threads import one_blas_thread

one_blas_thread()

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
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

TARGETS = {
    "lateness_15": "p99 ≤ 2 ms, max ≤ 5 ms",
    "lateness_50": "p99 ≤ 5 ms, max ≤ 20 ms",
    "pss_3000/5000": "≤ 1.6×",
    "pss_300/300": "≤ 1.3×",
    "pendulum": "≤ 1.5× in every run",
    "latency_1000": "≤ 250 ms",
}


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


class _Timed:
    """Times a learner's ``act`` and ``correct`` in the loop (a few hundred nanoseconds each)."""

    def __init__(self, learner: gpc.GPC) -> None:
        self.acts: list[float] = []
        self.corrections: list[float] = []
        act, correct = learner.act, learner.correct

        def timed_act(state):
            started = time.perf_counter()
            out = act(state)
            self.acts.append(time.perf_counter() - started)
            return out

        def timed_correct(state, action, h):
            started = time.perf_counter()
            out = correct(state, action, h)
            self.corrections.append(time.perf_counter() - started)
            return out

        learner.act, learner.correct = timed_act, timed_correct


def lunar_paced(points: int, human_points: int, seconds: float, fps: float, dashboard: bool, tmp: Path) -> dict:
    """A Lunar Lander session paced at ``fps`` for ``seconds``, with or without the recording worker: how late each
    action came, the step intervals, the maps' latency after a correction and the peak Pss of both processes."""
    env = gpc.make_env("lunarlander")
    learner = filled_lunar_learner(points, human_points)
    timed = _Timed(learner)
    teacher = OracleTeacher.for_env("lunarlander", env, feedback_rate=0.2, seed=0)
    stats = tmp / "stats.json"
    observers = [BackgroundDashboard(ENVS["lunarlander"], DashboardOptions(
        save=tmp / "lunar.rrd", frame_every=1, map_every=1, live=True, stats_out=stats))] if dashboard else []
    sampler = _PssSampler(observers[0] if observers else None)
    load = os.getloadavg()[0]
    sampler.start()
    history = gpc.teach(env, learner, teacher, None, seed=0, observers=observers, fps=fps,
                        total_steps=int(seconds * fps))
    sampler.stop()
    env.close()
    ms = np.asarray(history.step_intervals) * 1e3
    late = np.asarray(history.action_lateness) * 1e3
    period = 1e3 / fps
    out = {
        "fps": fps, "steps": len(late), "corrections": len(history.corrections),
        "lateness_ms": {"p50": round(float(np.percentile(late, 50)), 2),
                        "p99": round(float(np.percentile(late, 99)), 2), "max": round(float(late.max()), 1)},
        "interval_ms": {"p50": round(float(np.percentile(ms, 50)), 1), "p99": round(float(np.percentile(ms, 99)), 1),
                        "max": round(float(ms.max()), 1), "long_intervals": int(np.sum(ms > 1.5 * period))},
        "act_ms_p50": round(1e3 * float(np.median(timed.acts)), 1),
        "correct_ms_p50": round(1e3 * float(np.median(timed.corrections)), 1) if timed.corrections else None,
        "peak_pss_mb": round(sampler.peak_mb, 0),
        "load": [round(load, 1), round(os.getloadavg()[0], 1)],
    }
    if dashboard:
        worker = json.loads(stats.read_text())
        latency = np.asarray(worker["map_latency_s"]) * 1e3
        out["map_latency_ms_median"] = round(float(np.median(latency)), 1) if latency.size else None
        out["map_states"] = worker["map_states"]
        out["shared_factors"] = worker.get("shared")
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


def _sessions(text: str) -> list[tuple[int, int, float]]:
    """``300/300@50,3000/5000@15``: (policy points, human-model points, steps per second) each."""
    out = []
    for item in text.split(","):
        sizes, _, fps = item.partition("@")
        points, human = (int(x) for x in sizes.split("/"))
        out.append((points, human, float(fps or 50)))
    return out


def _in_fresh_process(points: int, human: int, seconds: float, fps: float, recorded: bool) -> dict:
    """One paced session in a process of its own, so that its peak memory is its own."""
    run = subprocess.run([sys.executable, __file__, "--one", f"{points},{human},{seconds},{fps},{int(recorded)}"],
                         capture_output=True, text=True, check=True)
    return json.loads(run.stdout.strip().splitlines()[-1])


def _span(values: list) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "—"
    lo, hi = min(values), max(values)
    return f"{lo:g}" if lo == hi else f"{lo:g}–{hi:g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--runs", type=int, default=3, help="alternations of each paced session, recorded and not")
    parser.add_argument("--pendulum-runs", type=int, default=5, help="runs of the Pendulum ratio (five alternations "
                                                                     "each)")
    parser.add_argument("--lunar", type=_sessions, default=_sessions("300/300@50,1000/1000@50,3000/5000@15,"
                                                                      "3000/5000@50"),
                        help="paced sessions: policy/human-model points@steps per second, comma-separated")
    parser.add_argument("--lunar-seconds", type=float, default=30.0, help="the length of each paced session")
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)  # one paced session, in a fresh process
    args = parser.parse_args()
    if args.one:
        points, human, seconds, fps, recorded = args.one.split(",")
        with tempfile.TemporaryDirectory() as tmp:
            print(json.dumps(lunar_paced(int(points), int(human), float(seconds), float(fps), recorded == "1",
                                         Path(tmp))))
        return
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # Warm up both (numba, imports, the recording stream; the plain session's first runs are slower too,
        # and with only the recorded one warmed the ratio came out 1.2-1.35 where it is 1.7-1.8).
        pendulum_session(tmp / "warmup.rrd", 2)
        pendulum_session(None, 2)
        # Alternate the two and take medians: on a shared 2-core machine single runs vary by ±30 %.
        pendulum = []
        for _ in range(args.pendulum_runs):
            plains, recordeds = [], []
            for _ in range(5):
                plains.append(pendulum_session(None))
                recordeds.append(pendulum_session(tmp / "pendulum.rrd"))
            plain, recorded = float(np.median(plains)), float(np.median(recordeds))
            pendulum.append({"plain_s": round(plain, 3), "recorded_s": round(recorded, 3),
                             "ratio": round(recorded / plain, 2)})
        size_mb = (tmp / "pendulum.rrd").stat().st_size / 1e6
        lunar = {}
        for points, human, fps in args.lunar:
            runs = []
            for _ in range(args.runs):
                runs.append({mode: _in_fresh_process(points, human, args.lunar_seconds, fps, mode == "recorded")
                             for mode in ("plain", "recorded")})
            lunar[f"{points}/{human}@{fps:g}"] = runs
    refresh_ms, scratch_ms, human_ms = map_refresh_ms(1000)
    result = {
        "load_average": [round(x, 1) for x in load] + [round(os.getloadavg()[0], 1)],
        "pendulum": pendulum, "pendulum_rrd_mb": round(size_mb, 1),
        "lunar_paced": lunar,
        "map_refresh_ms_one_action_N1000": round(refresh_ms, 2), "map_from_scratch_ms_N1000": round(scratch_ms, 1),
        "human_map_recompute_ms_N1000": round(human_ms, 1),
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"load average at the start (1, 5, 15 min) and at the end: {result['load_average']}\n")
    print("| measurement | recorded | not recorded | target |")
    print("|---|---|---|---|")
    ratios = [p["ratio"] for p in pendulum]
    print(f"| Pendulum, 30 episodes unpaced, recorded / not (medians of five alternations; runs: {len(pendulum)}) | "
          f"{', '.join(f'{r:g}×' for r in ratios)} | {_span([p['plain_s'] for p in pendulum])} s "
          f"(recorded {_span([p['recorded_s'] for p in pendulum])} s) | {TARGETS['pendulum']} |")
    print(f"| Pendulum recording | {size_mb:.1f} MB | | ≤ 50 MB |")
    for name, runs in lunar.items():
        sizes, fps = name.split("@")
        rec, plain = [r["recorded"] for r in runs], [r["plain"] for r in runs]

        def spans(rows, path):
            return _span([_dig(r, path) for r in rows])

        target = TARGETS.get(f"lateness_{fps}", "")
        print(f"| Lunar Lander {sizes} at {fps} steps/s: action lateness p50 / p99 / max (ms; runs: {len(runs)}) | "
              f"{spans(rec, 'lateness_ms.p50')} / {spans(rec, 'lateness_ms.p99')} / {spans(rec, 'lateness_ms.max')} | "
              f"{spans(plain, 'lateness_ms.p50')} / {spans(plain, 'lateness_ms.p99')} / "
              f"{spans(plain, 'lateness_ms.max')} | {target} |")
        print(f"| … step intervals p50 / p99 / max (ms), and how many were over 1.5 periods | "
              f"{spans(rec, 'interval_ms.p50')} / "
              f"{spans(rec, 'interval_ms.p99')} / {spans(rec, 'interval_ms.max')}, "
              f"{spans(rec, 'interval_ms.long_intervals')} of {rec[0]['steps']} | "
              f"{spans(plain, 'interval_ms.p50')} / "
              f"{spans(plain, 'interval_ms.p99')} / {spans(plain, 'interval_ms.max')}, "
              f"{spans(plain, 'interval_ms.long_intervals')} | |")
        print(f"| … act / correct in the loop (median ms) | {spans(rec, 'act_ms_p50')} / "
              f"{spans(rec, 'correct_ms_p50')} | {spans(plain, 'act_ms_p50')} / {spans(plain, 'correct_ms_p50')} | |")
        ratio = [r["peak_pss_mb"] / p["peak_pss_mb"] for r, p in zip(rec, plain, strict=True)]
        print(f"| … peak Pss of both processes, recorded / not | {_span([round(x, 2) for x in ratio])}× "
              f"({spans(rec, 'peak_pss_mb')} MB) | {spans(plain, 'peak_pss_mb')} MB | "
              f"{TARGETS.get(f'pss_{sizes}', '')} |")
        latency_target = TARGETS["latency_1000"] if sizes == "1000/1000" else ""
        print(f"| … maps' latency after a correction (median), map states drawn, factors shared | "
              f"{spans(rec, 'map_latency_ms_median')} ms, {spans(rec, 'map_states')}, "
              f"{all(r.get('shared_factors') for r in rec)} | | {latency_target} |")
        print(f"| … load average during the sessions | {spans(rec, 'load')} | {spans(plain, 'load')} | |")
    print(f"| map refresh after a correction, one action, N = 1000 (tracked) | {refresh_ms:.2f} ms "
          f"(from scratch: {scratch_ms:.0f} ms) | | ≤ 5 ms |")
    print(f"| σ_h(s, P(s)) map refresh (the points whose P(s) moved solved again), N = 1000 | {human_ms:.1f} ms | | |")


def _dig(row: dict, path: str):
    value = row
    for key in path.split("."):
        value = value.get(key) if isinstance(value, dict) else None
    if isinstance(value, list):  # the load before and after: their larger
        return max(value)
    return value


if __name__ == "__main__":
    main()
