"""The paper's studies as sweeps over (env, learner, error rate, seed), run in parallel processes.

- ``robustness``: {pendulum, cartpole, lunarlander} × {gpc, gpc-ns, coach} × e ∈ {0, 0.1, 0.2}, with the
  paper's static feedback rate γ = 5 % and again with 20 % (Sec. IV-A.1).
- ``learning-rate``: the normalised mean learning rate per correction, GPC and COACH on Pendulum at 0 % and
  20 % error (the paper's Fig. on the rate decaying as learning converges).
- ``active-learning``: the four cases of Table I on Cart-Pole with 10 % error, γ_c = 0.01, c_r = 0.01:
  (i) AL + ALR, (ii) AL with a constant rate r_c = 0.4, (iii) ALR at the per-episode feedback rate measured
  in (i), (iv) the constant rate at the per-episode feedback rate measured in (ii).

Every run is one seeded teaching session followed by a no-feedback evaluation of the final policy; each is
stored as JSON under ``OUT/runs/`` as soon as it finishes, so an interrupted sweep resumes where it stopped.
``write_outputs`` turns the runs into ``episodes.csv`` and ``summary.md`` (with a line per paper claim);
``viz.curves`` writes ``curves.rrd``. ``oracle_session`` (one seeded session with the oracle, then a no-feedback
evaluation) is what every run, and the learning benchmark, does.
"""

from __future__ import annotations

import csv
import hashlib
import json
import multiprocessing
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpc._threads import one_blas_thread
from gpc.envs import make_env
from gpc.loop import EpisodeRecord, History, Observer, StepEvent, evaluate, teach
from gpc.protocols import Action, Feedback, Learner, Teacher
from gpc.registry import make_learner
from teachers import FeedbackSchedule, OracleTeacher

__all__ = ["STUDIES", "Run", "SessionResult", "SweepError", "oracle_session", "plan", "run_sweep", "summarize_runs",
           "write_outputs"]


class SweepError(RuntimeError):
    """Some runs of a sweep failed; the others finished and are stored."""

ENVS = ("pendulum", "cartpole", "lunarlander")
LEARNERS = ("gpc", "gpc-ns", "coach")
ERRORS = (0.0, 0.1, 0.2)
EPISODES = {"pendulum": 30, "cartpole": 20, "lunarlander": 50}
# "Solved" for convergence: the training return an episode must reach.
THRESHOLDS = {"pendulum": -300.0, "cartpole": 195.0, "lunarlander": 200.0}
EVAL_EPISODES = 5


@dataclass(frozen=True)
class Run:
    """One teaching session of a sweep.

    Attributes:
        study: which study it belongs to.
        env: the environment.
        learner: gpc, gpc-ns or coach.
        error_rate: e.
        feedback_rate: γ (ignored where ``feedback_rates`` or ``active_learning`` say otherwise).
        seed: the training seed.
        episodes: how many episodes.
        case: a label within the study (the ablation's i–iv).
        active_learning: the oracle asks with the learner's query probability.
        overrides: learner settings (JSON-able) on top of the preset.
        feedback_rates: a feedback rate per episode (the ablation's iii and iv), or empty.
        preset: "tuned" or "paper" (Table II's values).
    """

    study: str
    env: str
    learner: str
    error_rate: float
    feedback_rate: float
    seed: int
    episodes: int
    case: str = ""
    active_learning: bool = False
    overrides: tuple[tuple[str, object], ...] = ()
    feedback_rates: tuple[float, ...] = ()
    preset: str = "tuned"

    @property
    def key(self) -> str:
        """A stable file name for this run's results."""
        text = json.dumps(asdict(self), sort_keys=True)
        digest = hashlib.sha1(text.encode()).hexdigest()[:10]
        label = f"{self.study}-{self.env}-{self.learner}-{self.case or 'x'}-e{self.error_rate:g}"
        return f"{label}-g{self.feedback_rate:.4g}-s{self.seed}-{digest}"

    @property
    def cell(self) -> tuple:
        """What the run is a replicate of (everything but the seed)."""
        return (self.study, self.env, self.learner, self.case, self.error_rate, self.feedback_rate)


STUDIES = ("robustness", "learning-rate", "active-learning")

# Table I's settings: γ_c = 0.01, c_r = 0.01, r_c = 0.4, 10 % erroneous feedback, on Cart-Pole.
_AL_GAIN = 1.0
_AL_SETTINGS = {"query_floor": 0.01, "constant_rate": 0.01, "query_gain": _AL_GAIN}


def plan(study: str, seeds: int, episodes: int | None = None, envs: Iterable[str] = ENVS) -> list[Run]:
    """The runs of a study (for ``active-learning``: cases i and ii; iii and iv follow from their results)."""
    envs = tuple(envs)
    runs: list[Run] = []
    if study == "robustness":
        for env in envs:
            for learner in LEARNERS:
                for error in ERRORS:
                    for rate in (0.05, 0.2):
                        runs += [Run(study, env, learner, error, rate, s, episodes or EPISODES[env])
                                 for s in range(seeds)]
    elif study == "learning-rate":
        for learner in ("gpc", "coach"):
            for error in (0.0, 0.2):
                runs += [Run(study, "pendulum", learner, error, 0.05, s, episodes or EPISODES["pendulum"])
                         for s in range(seeds)]
    elif study == "active-learning":
        # Table II's Cart-Pole values, as in the paper's ablation: the tuned preset solves Cart-Pole within an
        # episode or two in every case, which leaves nothing for the four cases to tell apart.
        n = episodes or EPISODES["cartpole"]
        runs += [Run(study, "cartpole", "gpc", 0.1, 0.0, s, n, case="i", active_learning=True,
                     overrides=tuple(sorted(_AL_SETTINGS.items())), preset="paper") for s in range(seeds)]
        runs += [Run(study, "cartpole", "gpc", 0.1, 0.0, s, n, case="ii", active_learning=True,
                     overrides=tuple(sorted({**_AL_SETTINGS, "adaptive_rate": False, "fixed_rate": 0.4}.items())),
                     preset="paper")
                 for s in range(seeds)]
    else:
        raise ValueError(f"unknown study {study!r}: use one of {', '.join(STUDIES)} or all")
    return runs


def follow_up(runs: list[Run], results: dict[str, dict]) -> list[Run]:
    """The ablation's cases iii and iv, at the per-episode feedback rates measured in cases i and ii.

    "The same feedback rate" is read as the same probability of correcting a wrong action: per episode, the
    mean over seeds of case i's (or ii's) query probability on the steps whose action was outside the
    dead-zone. (Matching the fraction of all steps with feedback instead would hand iii and iv fewer
    corrections, because a static γ only applies to wrong actions and the AL cases' policies differ.)
    """
    out = []
    for source, target, adaptive in (("i", "iii", True), ("ii", "iv", False)):
        base = [r for r in runs if r.study == "active-learning" and r.case == source]
        if not base or not all(r.key in results for r in base):
            continue
        rates = np.nanmean([[e["effective_gamma"] for e in results[r.key]["episodes"]] for r in base], axis=0)
        rates = np.nan_to_num(rates, nan=float(np.nanmean(rates)) if np.isfinite(np.nanmean(rates)) else 0.0)
        settings = {**_AL_SETTINGS, "adaptive_rate": adaptive, "fixed_rate": 0.4}
        out += [Run("active-learning", r.env, r.learner, r.error_rate, float(np.mean(rates)), r.seed, r.episodes,
                    case=target, overrides=tuple(sorted(settings.items())),
                    feedback_rates=tuple(round(float(x), 6) for x in rates), preset=r.preset) for r in base]
    return out


@dataclass(frozen=True)
class SessionResult:
    """What one oracle session produced: the taught learner, its history and its evaluation."""

    learner: Learner
    history: History
    eval_returns: np.ndarray
    seconds: float


def oracle_session(
    env_name: str,
    learner_name: str,
    *,
    feedback_rate: float,
    error_rate: float,
    seed: int,
    episodes: int,
    eval_episodes: int,
    eval_seed: int,
    variant: str = "tuned",
    overrides: dict[str, Any] | None = None,
    active_learning: bool = False,
    feedback_rates: tuple[float, ...] = (),
    observers: Callable[[Teacher], list[Observer]] | None = None,
) -> SessionResult:
    """Teach one seeded session with the oracle, then evaluate the final policy without feedback.

    Args:
        env_name: the environment.
        learner_name: a registered learner.
        feedback_rate: γ.
        error_rate: e.
        seed: seeds the session (env, teacher).
        episodes: how many episodes to teach.
        eval_episodes: how many no-feedback episodes to evaluate on.
        eval_seed: the evaluation episodes' seed.
        variant: "tuned" or "paper" presets.
        overrides: learner settings on top of the preset.
        active_learning: the oracle asks with the learner's query probability.
        feedback_rates: a feedback rate per episode instead of γ (the ablation's iii and iv).
        observers: given the oracle, the observers to attach.
    """
    env = make_env(env_name)
    try:
        learner = make_learner(learner_name, env, variant=variant, **(overrides or {}))
        oracle = OracleTeacher.for_env(env_name, env, feedback_rate=feedback_rate, error_rate=error_rate, seed=seed,
                                       active_learning=active_learning)
        teacher: Teacher = _PerEpisodeRate(oracle, feedback_rates) if feedback_rates else oracle
        started = time.perf_counter()
        history = teach(env, learner, teacher, episodes, seed=seed,
                        observers=observers(oracle) if observers else ())
        returns = evaluate(env, learner, eval_episodes, seed=eval_seed)
        return SessionResult(learner, history, returns, time.perf_counter() - started)
    finally:
        env.close()


class _Rates(Observer):
    """Per episode: the mean normalised learning rate (r over its largest value) and the effective γ."""

    def __init__(self, oracle: OracleTeacher) -> None:
        self.oracle = oracle
        self.per_episode: list[float] = []
        self.gamma: list[float] = []
        self._sum = self._n = 0.0

    def on_step(self, event: StepEvent) -> None:
        if event.update is not None:
            r = event.update.rate[np.isfinite(event.update.rate)]
            self._sum += float(np.sum(r))
            self._n += r.size

    def on_episode_end(self, record: EpisodeRecord) -> None:
        self.per_episode.append(self._sum / self._n if self._n else float("nan"))
        self._sum = self._n = 0.0
        wrong = self.oracle.wrong_actions
        self.gamma.append(self.oracle.asked_probability / wrong if wrong else float("nan"))


def execute(run: Run) -> dict:
    """Teach and evaluate one run (in a worker process)."""
    rates: list[_Rates] = []

    def observers(oracle: OracleTeacher) -> list[Observer]:
        rates.append(_Rates(oracle))
        return rates

    result = oracle_session(
        run.env, run.learner, feedback_rate=run.feedback_rate, error_rate=run.error_rate, seed=run.seed,
        episodes=run.episodes, eval_episodes=EVAL_EPISODES, eval_seed=100_000 + run.seed, variant=run.preset,
        overrides=dict(run.overrides), active_learning=run.active_learning, feedback_rates=run.feedback_rates,
        observers=observers,
    )
    r_max = result.learner.learning_rate_range()[1]
    per_episode, gamma = rates[0].per_episode, rates[0].gamma
    return {
        "run": asdict(run),
        "key": run.key,
        "seconds": result.seconds,
        "eval_return": float(np.mean(result.eval_returns)),
        "eval_returns": result.eval_returns.tolist(),
        "episodes": [
            {
                "episode": e.episode, "return": e.ret, "corrections": int(e.corrections.sum()),
                "feedback_rate": e.feedback_rate, "mean_learning_rate": e.mean_rate,
                "normalised_learning_rate": per_episode[i] / r_max if r_max else float("nan"),
                "dictionary_size": e.dictionary_size, "effective_gamma": gamma[i],
            }
            for i, e in enumerate(result.history.episodes)
        ],
    }


class _PerEpisodeRate:
    """An oracle whose feedback rate follows a list, one value per episode (the ablation's iii and iv)."""

    def __init__(self, oracle: OracleTeacher, rates: tuple[float, ...]) -> None:
        self.oracle = oracle
        self.rates = rates
        self.control = oracle.control

    def reset(self, seed: int | None = None) -> None:
        self.oracle.reset(seed)
        episode = min(max(self.oracle.episode, 0), len(self.rates) - 1)
        self.oracle.schedule = FeedbackSchedule("constant", min(max(self.rates[episode], 0.0), 1.0))

    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        return self.oracle.advise(state, action)

    def close(self) -> None:
        self.oracle.close()


def run_sweep(
    runs: list[Run],
    out: Path,
    jobs: int,
    progress: Callable[[int, int, dict | None], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> dict[str, dict]:
    """Run what is not done yet in ``out/runs``, ``jobs`` at a time; returns every run's results by key."""
    store = out / "runs"
    store.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    todo = []
    for run in runs:
        path = store / f"{run.key}.json"
        if path.is_file():
            try:
                results[run.key] = json.loads(path.read_text())
                continue
            except json.JSONDecodeError:
                path.unlink()  # a half-written file from an interrupted sweep: run it again
        todo.append(run)
    done = len(runs) - len(todo)
    if progress:
        progress(done, len(runs), None)
    if not todo:
        return results
    # Spawned workers inherit one BLAS thread each: on 2 cores, oversubscription costs many times over.
    one_blas_thread(force=True)
    context = multiprocessing.get_context("spawn")
    # Long runs first, so that the last minutes are not spent waiting on one Lunar Lander run.
    todo.sort(key=lambda r: -(r.episodes * {"lunarlander": 10, "pendulum": 2}.get(r.env, 1)))
    failures: list[str] = []
    with ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=context) as pool:
        futures = {pool.submit(execute, run): run for run in todo}
        try:
            for future in as_completed(futures):
                run = futures[future]
                try:
                    result = future.result()
                except Exception as exc:  # one broken run must not lose the others: report, go on
                    failures.append(f"{run.key}: {type(exc).__name__}: {exc}")
                    continue
                tmp = store / f"{run.key}.json.tmp"
                tmp.write_text(json.dumps(result))
                tmp.replace(store / f"{run.key}.json")
                results[run.key] = result
                done += 1
                if progress:
                    progress(done, len(runs), result)
                if stop and stop():
                    for f in futures:
                        f.cancel()
                    break
        except KeyboardInterrupt:
            for f in futures:
                f.cancel()
            raise
    if failures:
        raise SweepError(f"{len(failures)} of {len(todo)} runs failed (the rest are stored in {store}): "
                         + "; ".join(failures[:3]))
    return results


# ------------------------------------------------------------------------------------------ outputs
@dataclass
class Cell:
    """The replicates of one setting."""

    study: str
    env: str
    learner: str
    case: str
    error_rate: float
    feedback_rate: float
    results: list[dict] = field(default_factory=list)

    @property
    def label(self) -> str:
        """A short name for tables and curves."""
        parts = [self.env, self.learner + (f" ({self.case})" if self.case else "")]
        parts.append(f"e={self.error_rate:g}")
        if self.study != "active-learning":
            parts.append(f"γ={self.feedback_rate:g}")
        return ", ".join(parts)

    def curve(self, key: str) -> np.ndarray:
        """``(seeds, episodes)`` of a per-episode quantity."""
        return np.array([[e[key] for e in r["episodes"]] for r in self.results], dtype=np.float64)

    def final(self) -> tuple[float, float]:
        """The no-feedback evaluation return of the final policies: mean and sd over seeds."""
        values = np.array([r["eval_return"] for r in self.results])
        return float(values.mean()), float(values.std())

    def episodes_to(self, threshold: float) -> float:
        """The mean (over seeds) first episode whose training return reaches ``threshold``; NaN if some never do."""
        firsts = []
        for returns in self.curve("return"):
            hit = np.flatnonzero(returns >= threshold)
            if not hit.size:
                return float("nan")
            firsts.append(hit[0] + 1)
        return float(np.mean(firsts))

    def area(self) -> float:
        """The mean training return over all episodes (the area under the learning curve), mean over seeds."""
        return float(self.curve("return").mean())

    def corrections(self) -> float:
        """The mean total number of corrections."""
        return float(self.curve("corrections").sum(axis=1).mean())


def summarize_runs(results: Iterable[dict]) -> list[Cell]:
    """Group run results into cells, in a stable order."""
    cells: dict[tuple, Cell] = {}
    for result in results:
        run = result["run"]
        key = (run["study"], run["env"], run["learner"], run["case"], run["error_rate"], run["feedback_rate"])
        if key not in cells:
            cells[key] = Cell(*key)
        cells[key].results.append(result)
    order = {name: i for i, name in enumerate(STUDIES)}
    env_order = {name: i for i, name in enumerate(ENVS)}
    learner_order = {name: i for i, name in enumerate(LEARNERS)}
    return sorted(cells.values(), key=lambda c: (order.get(c.study, 9), env_order.get(c.env, 9), c.case,
                                                 learner_order.get(c.learner, 9), c.feedback_rate, c.error_rate))


CSV_FIELDS = ["study", "case", "env", "learner", "error_rate", "feedback_rate", "seed", "episode", "return",
              "corrections", "feedback_fraction", "mean_learning_rate", "normalised_learning_rate",
              "dictionary_size", "eval_return"]


def write_csv(path: Path, results: Iterable[dict]) -> None:
    """One row per run × episode; the final policy's evaluation return on each run's last row."""
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        writer.writeheader()
        for result in sorted(results, key=lambda r: r["key"]):
            run = result["run"]
            last = len(result["episodes"]) - 1
            for e in result["episodes"]:
                writer.writerow({
                    "study": run["study"], "case": run["case"], "env": run["env"], "learner": run["learner"],
                    "error_rate": run["error_rate"], "feedback_rate": run["feedback_rate"], "seed": run["seed"],
                    "episode": e["episode"], "return": round(e["return"], 3), "corrections": e["corrections"],
                    "feedback_fraction": round(e["feedback_rate"], 5),
                    "mean_learning_rate": _num(e["mean_learning_rate"]),
                    "normalised_learning_rate": _num(e["normalised_learning_rate"]),
                    "dictionary_size": e["dictionary_size"],
                    "eval_return": round(result["eval_return"], 3) if e["episode"] == last else "",
                })


def _num(value: float) -> str | float:
    return "" if value is None or not np.isfinite(value) else round(float(value), 5)


def claims(cells: list[Cell]) -> list[tuple[str, bool | None, str]]:
    """Each paper claim: (claim, held? (None: not measured here), the evidence in numbers)."""
    by = {(c.study, c.env, c.learner, c.case, c.error_rate, c.feedback_rate): c for c in cells}
    out: list[tuple[str, bool | None, str]] = []

    def get(env, learner, error, rate=0.05, study="robustness", case=""):
        return by.get((study, env, learner, case, error, rate))

    final_rows, conv_rows, robust_rows = [], [], []
    final_ok = conv_ok = robust_ok = True
    seen = False
    for env in ENVS:
        g, c = get(env, "gpc", 0.0), get(env, "coach", 0.0)
        if g and c:
            seen = True
            gm, cm = g.final()[0], c.final()[0]
            final_ok &= gm > cm  # strictly: where both solve the task, GPC has not beaten COACH
            final_rows.append(f"{env} {gm:.0f} vs {cm:.0f}")
            ge, ce = g.episodes_to(THRESHOLDS[env]), c.episodes_to(THRESHOLDS[env])
            faster = (np.isnan(ce) and not np.isnan(ge)) or (not np.isnan(ge) and ge <= ce)
            conv_ok &= bool(faster)
            conv_rows.append(f"{env} {_ep(ge)} vs {_ep(ce)} episodes to {THRESHOLDS[env]:g}")
        g2, c2 = get(env, "gpc", 0.2), get(env, "coach", 0.2)
        if g2 and c2:
            gm, cm = g2.final()[0], c2.final()[0]
            robust_ok &= gm > cm
            robust_rows.append(f"{env} {gm:.0f} vs {cm:.0f}")
    if seen:
        out.append(("GPC beats COACH in final performance on all three tasks (γ = 5 %, e = 0)", final_ok,
                    "; ".join(final_rows)))
        out.append(("GPC converges faster than COACH (γ = 5 %, e = 0)", conv_ok, "; ".join(conv_rows)))
        out.append(("GPC is more robust to erroneous feedback than COACH (γ = 5 %, e = 20 %)", robust_ok,
                    "; ".join(robust_rows)))
        c = get("lunarlander", "coach", 0.0)
        if c:
            cm = c.final()[0]
            out.append(("COACH fails on Lunar Lander (final return below the 200 that counts as solved)", cm < 200,
                        f"COACH {cm:.0f}"))
    cases = {case: by.get(("active-learning", "cartpole", "gpc", case, 0.1, _rate_of(cells, case)))
             for case in ("i", "ii", "iii", "iv")}
    if all(cases.values()):
        # Ranked by the mean training return (the area under the learning curve): how fast and how well a
        # case learns, which the final return alone cannot tell apart once every case solves the task.
        areas = {case: cell.area() for case, cell in cases.items()}
        best = all(areas["i"] > v for k, v in areas.items() if k != "i")  # a tie is not "the best"
        out.append(("AL + ALR (case i) is the best of the four ablation cases (mean training return)", best,
                    ", ".join(f"{k}: {v:.1f} (final {cases[k].final()[0]:.0f})" for k, v in areas.items())))
        out.append(("Active learning beats the same feedback rate without it (i > iii and ii > iv)",
                    areas["i"] > areas["iii"] and areas["ii"] > areas["iv"],
                    f"i {areas['i']:.1f} vs iii {areas['iii']:.1f}; ii {areas['ii']:.1f} vs iv {areas['iv']:.1f}"))
    lr = [c for c in cells if c.study == "learning-rate" and c.learner == "gpc"]
    if lr:
        rows, ok = [], True
        for cell in lr:
            curve = np.nanmean(cell.curve("normalised_learning_rate"), axis=0)
            early, late = np.nanmean(curve[:3]), np.nanmean(curve[-3:])
            ok &= bool(late < early)
            rows.append(f"e={cell.error_rate:g}: {early:.2f} → {late:.2f}")
        out.append(("GPC's learning rate decays as learning converges (first vs last 3 episodes)", ok, "; ".join(rows)))
    return out


def _rate_of(cells: list[Cell], case: str) -> float:
    for c in cells:
        if c.study == "active-learning" and c.case == case:
            return c.feedback_rate
    return float("nan")


def _ep(value: float) -> str:
    return "never" if np.isnan(value) else f"{value:.1f}"


def write_summary(path: Path, cells: list[Cell], seconds: float | None = None) -> str:
    """``summary.md``: a table per study and a line per paper claim."""
    lines = ["# Reproduction of the paper's studies", ""]
    if cells:
        seeds = max(len(c.results) for c in cells)
        lines.append(f"Seeds per cell: {seeds}. Final return: no-feedback evaluation of the final policy over "
                     f"{EVAL_EPISODES} episodes, mean ± sd over seeds." + (f" Wall time: {seconds / 60:.1f} min."
                                                                           if seconds else ""))
        lines.append("")
    for study in STUDIES:
        rows = [c for c in cells if c.study == study]
        if not rows:
            continue
        lines += [f"## {study}", "", "| cell | final return | mean training return | episodes to solved | "
                  "corrections | feedback rate | normalised learning rate (first → last episode) |",
                  "|---|---|---|---|---|---|---|"]
        for c in rows:
            mean, sd = c.final()
            lr = np.nanmean(c.curve("normalised_learning_rate"), axis=0)
            fb = np.mean(c.curve("feedback_rate"))
            solved = _ep(c.episodes_to(THRESHOLDS[c.env]))
            lines.append(f"| {c.label} | {mean:.1f} ± {sd:.1f} | {c.area():.1f} | {solved} | "
                         f"{c.corrections():.0f} | {fb:.3f} | {_num(lr[0]) if lr.size else ''} → "
                         f"{_num(lr[-1]) if lr.size else ''} |")
        lines.append("")
    found = claims(cells)
    if found:
        lines += ["## The paper's claims", ""]
        for claim, held, evidence in found:
            mark = "held" if held else "did NOT hold"
            lines.append(f"- **{mark}**: {claim} — {evidence}")
        lines.append("")
    text = "\n".join(lines)
    path.write_text(text)
    return text


def write_outputs(out: Path, results: dict[str, dict], seconds: float | None = None) -> list[Cell]:
    """``episodes.csv`` and ``summary.md`` in ``out``; returns the cells (for the curves)."""
    cells = summarize_runs(results.values())
    write_csv(out / "episodes.csv", results.values())
    write_summary(out / "summary.md", cells, seconds)
    return cells
