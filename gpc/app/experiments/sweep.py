"""The paper's studies as sweeps over (env, learner, error rate, seed), run in parallel processes.

- ``robustness``: {pendulum, cartpole, lunarlander} × {gpc, gpc-ns, coach} × e ∈ {0, 0.1, 0.2}, at the paper's
  static feedback rate γ = 5 % (Sec. IV-A.1; ``rates`` adds others, e.g. 20 %, which no claim reads), and per
  task the untaught policy (no episode: every learner starts from action 0), what "unable to achieve any
  performance" is measured against.
- ``learning-rate``: the normalised learning rate per feedback instance, GPC, GPC-NS and COACH on Pendulum at
  0 % and 20 % error (Fig. 6: the rate decaying as learning converges).
- ``active-learning``: the four cases of Table I on Cart-Pole with 10 % error, γ_c = 0.01, c_r = 0.01 (Sec. V-B):
  (i) AL + ALR, (ii) AL with a constant rate r_c = 0.4, (iii) ALR and (iv) the constant rate, each without AL
  and with as many corrections per episode as the same seed of (i), resp. (ii), received (see ``follow_up``).
- ``teachers`` (ours, not the paper's): GPC and COACH with and without credit assignment and GPC-NS, taught by an
  oracle that errs like a person (``teachers.models``), one model at a time and all together ("human"), on the
  three tasks (``TEACHER_CASES``); its hypotheses are judged like the paper's claims (``claims.TEACHER_CLAIMS``).

Every study runs under each preset asked for ("paper": Table II; "tuned": ``gpc.presets``); a learner whose
presets are the same under both (COACH, for which the paper gives no values) runs once and serves both
(``shared``). Every run is ``teachers.session.oracle_session``: one seeded teaching session with the oracle
followed by a no-feedback evaluation of the final policy on ``EVAL_EPISODES`` episodes. The training seeds
start at ``FIRST_SEED``, apart from every seed a search or hand-tuning of the presets used (``TUNING_SEEDS``).
Each is stored as JSON under ``OUT/runs/`` as soon as it finishes, so an interrupted sweep resumes where it
stopped; ``report`` turns the runs into tables and verdicts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gpc.app.backends import Backend, LocalBackend
from gpc.app.outputs import write_file
from gpc.app.registry import FIXED_CREDIT_DELAY, auto_credit
from gpc.envs import TASKS
from gpc.loop import EpisodeRecord, Observer, SessionInfo, StepEvent
from gpc.registry import make_learner
from teachers.oracle import OracleTeacher
from teachers.session import oracle_session
from teachers.spec import mean_delay, parse_teacher_model

__all__ = ["ALL_STUDIES", "CREDIT", "ENVS", "ERRORS", "EVAL_EPISODES", "EVAL_SEED", "FEEDBACK_RATES", "FIRST_SEED",
           "LEARNERS",
           "PRESETS", "REQUIRED", "STUDIES", "TEACHER_CASES", "TUNING_SEEDS", "UNTAUGHT", "Run", "SweepError",
           "execute", "follow_up", "load_result", "load_results", "overlap", "plan", "plan_presets", "run_settings",
           "run_sweep", "shared", "teacher_delay", "with_preset"]


class SweepError(RuntimeError):
    """Some runs of a sweep failed; the others finished and are stored."""

ENVS = tuple(TASKS)
LEARNERS = ("gpc", "gpc-ns", "coach")
ERRORS = (0.0, 0.1, 0.2)
FEEDBACK_RATES = (0.05,)
"""The robustness study's feedback rates γ: the paper's 5 % (Sec. IV-A.1)."""
PRESETS = ("paper", "tuned")
"""The presets every claim is judged under: Table II's values ("paper") and ours (``gpc.presets``)."""
EVAL_EPISODES = 30
"""No-feedback episodes per final policy: enough that a cell's mean moves less than its 95 % interval between
two evaluation seeds (benchmarks/eval_noise.py measures it; docs/reproduction.md has the numbers)."""
EVAL_SEED = 100_000
"""The evaluation episodes of training seed s start at seed EVAL_SEED + s."""
FIRST_SEED = 10_000
"""The reproduction's first training seed: seeds FIRST_SEED, FIRST_SEED + 1, ... are apart from ``TUNING_SEEDS``."""
TUNING_SEEDS: tuple[tuple[str, int, int], ...] = (
    ("the gpc tune searches' training seeds (GPC-CS and GPC-NS on Pendulum, GPC-NS on Cart-Pole) and the "
     "hand-tuning's (GPC-CS on Cart-Pole and Lunar Lander, COACH's grids)", 0, 9),
    ("the learning benchmark's (benchmarks/learning.py), which chose between two Pendulum candidates", 100, 119),
    ("Cart-Pole's wrong-feedback measurements (benchmarks/wrong_feedback.py)", 200, 259),
    ("those that chose Cart-Pole's policy noise, and the noise checks on Pendulum and Lunar Lander", 300, 399),
    ("Cart-Pole's policy noise, measured", 500, 699),
    ("the benchmarks' evaluation seeds (1000 + s)", 1_000, 1_699),
    ("gpc tune's evaluation seeds (2 000 000 + s)", 2_000_000, 2_000_999),
)
"""(what, first, last): every seed a search, a hand-tuning or a check of the presets used, as docs/tuning.md and
the README record them; the reproduction's seeds must miss them all (``overlap``)."""
UNTAUGHT = "untaught"
"""The robustness study's case of the policy before any feedback (no episode taught)."""


def overlap(seeds: Iterable[int]) -> list[str]:
    """The ``TUNING_SEEDS`` entries that share a seed with ``seeds`` (empty: the seeds are out of sample)."""
    chosen = set(seeds)
    return [what for what, first, last in TUNING_SEEDS if any(first <= s <= last for s in chosen)]


def shared(env: str, learner: str) -> bool:
    """Whether the learner's preset is the same under every variant, so that one run (preset "tuned") serves both.

    COACH always (the paper gives no values for it), and GPC-NS where it has no tuned preset.
    """
    from gpc.presets import preset

    return len({repr(preset(env, learner, variant)) for variant in PRESETS}) == 1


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
        correction_budget: corrections per episode to give, no more (the ablation's iii and iv), or empty.
        teacher_model: teacher models on top of the oracle (a ``--teacher-model`` spec), or "".
        total_steps: a budget of steps instead of ``episodes`` (0: none).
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
    correction_budget: tuple[int, ...] = ()
    teacher_model: str = ""
    total_steps: int = 0

    @property
    def key(self) -> str:
        """A stable file name for this run's results."""
        fields = asdict(self)
        for later in ("teacher_model", "total_steps"):  # fields that came later: runs without them keep their names
            if not fields[later]:
                del fields[later]
        text = json.dumps(fields, sort_keys=True)
        digest = hashlib.sha1(text.encode()).hexdigest()[:10]
        label = f"{self.study}-{self.env}-{self.learner}-{self.case or 'x'}-e{self.error_rate:g}"
        return f"{label}-g{self.feedback_rate:.4g}-s{self.seed}-{digest}"

    @property
    def cell(self) -> tuple:
        """What the run is a replicate of (everything but the seed)."""
        return (self.study, self.env, self.learner, self.case, self.error_rate, self.feedback_rate)


STUDIES = ("robustness", "learning-rate", "active-learning")  # the paper's ("all")
ALL_STUDIES = (*STUDIES, "teachers")

# The teachers study: each teacher model alone and the human-like combination (``--teacher-model`` specs,
# teachers.models), and the plain oracle. Delays follow TAMER's 0.2–0.6 s window (Knox & Stone 2009).
TEACHER_CASES = {
    "oracle": "",
    "delay": "delay=0.3",
    "jitter": "delay=0.4,jitter=0.15",
    "lapse": "lapse=0.3",
    "fatigue": "fatigue=100",
    "threshold": "threshold=0.1",
    "bias": "bias=0.1",
    "onedim": "onedim=1",
    "repeat": "repeat=0.3",
    "human": "human",
    # Beside the pessimistic models (reported, never used to reach a target): a person who reacts as late as
    # "delay" but anticipates as far ahead (the paper's people, Sec. V-C), and one who holds the key down while the
    # error lasts (the keyboard's repeat) instead of pressing now and then.
    "anticipate": "delay=0.3,anticipate=0.3",
    "hold": "delay=0.3,hold=10",
}
CREDIT = "+credit"  # the case suffix of credit-assigned GPC runs


def teacher_delay(spec: str) -> float:
    """The mean reaction delay (s) of a ``--teacher-model`` spec, 0 without one."""
    return (mean_delay(parse_teacher_model(spec)) if spec else None) or 0.0


def _teacher_runs(env: str, seeds: int, episodes: int | None, total_steps: int = 0) -> list[Run]:
    """The teachers study's runs on one task.

    Every model × {gpc, gpc-ns, coach}, and credit-assigned GPC and COACH under every model with a delay: GPC
    estimates the delay itself (``credit_auto``: nobody tells a learner a person's delay), COACH, which cannot,
    gets the fixed delay a person's session assumes for it (``FIXED_CREDIT_DELAY``, 0.3 s) in steps at the env's
    frame rate: neither is told the model's delay. ``onedim`` only where there is more than
    one action dimension. With ``total_steps`` every run has that budget of steps instead of episodes.
    """
    n = episodes or TASKS[env].episodes
    gamma = TASKS[env].teacher_gamma
    fps = TASKS[env].frame_rate
    auto = tuple(sorted(auto_credit(fps).items()))
    runs = []
    for name, spec in TEACHER_CASES.items():
        if name == "onedim" and env != "lunarlander":
            continue
        for learner in LEARNERS:
            runs += [Run("teachers", env, learner, 0.0, gamma, s, n, case=name, teacher_model=spec,
                         total_steps=total_steps) for s in range(seeds)]
        delay = teacher_delay(spec)
        if delay > 0:
            # COACH's own credit assigner (Celemin & Ruiz-del-Solar 2019), as --credit sets it: a window of one
            # step at the delay a person's session assumes for it (it cannot estimate one; nor is it told the
            # model's).
            steps = int(round(FIXED_CREDIT_DELAY * fps))
            for learner, credit in (("gpc", auto), ("coach", (("credit_assignment", 1), ("credit_delay", steps)))):
                runs += [Run("teachers", env, learner, 0.0, gamma, s, n, case=name + CREDIT, teacher_model=spec,
                             overrides=credit, total_steps=total_steps) for s in range(seeds)]
    return runs

# Table I's settings: γ_c = 0.01, c_r = 0.01, r_c = 0.4, 10 % erroneous feedback, on Cart-Pole.
_AL_GAIN = 1.0
_AL_SETTINGS = {"query_floor": 0.01, "constant_rate": 0.01, "query_gain": _AL_GAIN}


def plan(study: str, seeds: int, episodes: int | None = None, envs: Iterable[str] = ENVS, preset: str = "tuned",
         first_seed: int = FIRST_SEED, rates: Iterable[float] = FEEDBACK_RATES, total_steps: int = 0) -> list[Run]:
    """The runs of a study under one preset, on training seeds ``first_seed`` … ``first_seed + seeds − 1``.

    For ``active-learning``: cases i and ii; iii and iv follow from their results (``follow_up``).
    ``total_steps`` (the teachers study only) gives every run a budget of steps instead of episodes.
    """
    envs = tuple(envs)
    runs: list[Run] = []
    if study == "robustness":
        for env in envs:
            for learner in LEARNERS:
                for error in ERRORS:
                    for rate in rates:
                        runs += [Run(study, env, learner, error, rate, s, episodes or TASKS[env].episodes,
                                     preset=preset) for s in range(seeds)]
            # What every learner starts from (action 0 everywhere), evaluated as the taught ones are.
            runs += [Run(study, env, "coach", 0.0, 0.0, s, 0, case=UNTAUGHT, preset=preset) for s in range(seeds)]
    elif study == "learning-rate":
        for learner in LEARNERS:
            for error in (0.0, 0.2):
                runs += [Run(study, "pendulum", learner, error, 0.05, s, episodes or TASKS["pendulum"].episodes,
                             preset=preset) for s in range(seeds)]
    elif study == "active-learning":
        # Table I's cases on Cart-Pole, with Sec. V-B's rates on top of the preset (Table II's, or ours).
        n = episodes or TASKS["cartpole"].episodes
        runs += [Run(study, "cartpole", "gpc", 0.1, 0.0, s, n, case="i", active_learning=True,
                     overrides=tuple(sorted(_AL_SETTINGS.items())), preset=preset) for s in range(seeds)]
        runs += [Run(study, "cartpole", "gpc", 0.1, 0.0, s, n, case="ii", active_learning=True,
                     overrides=tuple(sorted({**_AL_SETTINGS, "adaptive_rate": False, "fixed_rate": 0.4}.items())),
                     preset=preset)
                 for s in range(seeds)]
    elif study == "teachers":
        for env in envs:
            runs += [dataclasses.replace(r, preset=preset) for r in _teacher_runs(env, seeds, episodes, total_steps)]
    else:
        raise ValueError(f"unknown study {study!r}: use one of {', '.join(ALL_STUDIES)} or all")
    return [dataclasses.replace(r, seed=r.seed + first_seed) for r in runs]


def plan_presets(study: str, seeds: int, episodes: int | None = None, envs: Iterable[str] = ENVS,
                 presets: Iterable[str] = PRESETS, first_seed: int = FIRST_SEED,
                 rates: Iterable[float] = FEEDBACK_RATES, total_steps: int = 0) -> list[Run]:
    """The runs of a study under each preset; a run that two presets would make alike (``shared``) once.

    A shared learner's runs carry the preset "tuned" whichever presets are asked for, so that a sweep under one
    preset and a sweep under both find the same stored runs.
    """
    runs: list[Run] = []
    seen: set[str] = set()
    for chosen in presets:
        for run in plan(study, seeds, episodes, envs, chosen, first_seed, tuple(rates), total_steps):
            if shared(run.env, run.learner):
                run = dataclasses.replace(run, preset="tuned")
            if run.key not in seen:
                seen.add(run.key)
                runs.append(run)
    return runs


def follow_up(runs: list[Run], results: dict[str, dict]) -> list[Run]:
    """The ablation's cases iii and iv, with the feedback that cases i and ii received.

    Table I promises "the same feedback rate for fair comparison". Replaying i's (ii's) probability of
    correcting a wrong action is not that: iii's (iv's) policy makes a different number of wrong actions, so it
    got a different number of corrections (fewer, in our runs). We match the amount instead: seed s of iii
    (iv) gets, per episode, as many corrections as seed s of i (ii) got, cumulatively (a shortfall in one
    episode is owed in the next, a correction beyond what is owed is not given). The oracle still decides
    *where* (at random among the wrong actions, without AL), which is what the ablation isolates. The first
    episode starts at i's (ii's) effective γ; later ones at what is owed over the wrong actions of the last.
    """
    out = []
    for source, target, adaptive in (("i", "iii", True), ("ii", "iv", False)):
        base = [r for r in runs if r.study == "active-learning" and r.case == source]
        if not base or not all(r.key in results for r in base):
            continue
        settings = {**_AL_SETTINGS, "adaptive_rate": adaptive, "fixed_rate": 0.4}
        for r in base:
            episodes = results[r.key]["episodes"]
            gamma = np.nan_to_num(np.array([e["effective_gamma"] for e in episodes], dtype=np.float64), nan=0.0)
            out.append(Run("active-learning", r.env, r.learner, r.error_rate, 0.0, r.seed, r.episodes, case=target,
                           overrides=tuple(sorted(settings.items())),
                           feedback_rates=tuple(round(float(x), 6) for x in gamma), preset=r.preset,
                           correction_budget=tuple(int(e["corrections"]) for e in episodes)))
    return out


def with_preset(runs: list[Run], presets: Any) -> list[Run]:
    """The runs with a preset file's settings (``gpc.presets.PresetFile``) for their env and learner.

    A run the file has settings for uses the file's base variant, with the file's settings under the run's own
    (a study's fixed settings, such as the ablation's, win); the others are unchanged.
    """
    out = []
    for run in runs:
        settings = presets.overrides(run.env, run.learner)
        if not settings:
            out.append(run)
            continue
        merged = {**settings, **dict(run.overrides)}
        frozen = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in merged.items()))
        out.append(dataclasses.replace(run, overrides=frozen, preset=presets.base))
    return out


class _Rates(Observer):
    """What a run records about its learning rates and feedback.

    The learning rate of every correction (Fig. 6 is per feedback instance), per episode its mean normalised
    value and the effective γ, and the ALR of eq. (8) averaged over every step.
    """

    def __init__(self, oracle: OracleTeacher, every_step: bool = False) -> None:
        self.oracle = oracle
        self.every_step = every_step
        self.per_episode: list[float] = []
        self.gamma: list[float] = []
        self.corrections: list[float] = []
        self._sum = self._n = 0.0
        self._alr_sum = 0.0
        self._alr_n = 0
        self._var_sum = 0.0
        self._c_r: float | None = None

    def on_session_start(self, info: SessionInfo) -> None:
        low, high = info.learner.learning_rate_range()
        self._c_r = low if info.learner.has_gp_maps and high > low else None

    def on_step(self, event: StepEvent) -> None:
        if self.every_step and self._c_r is not None:  # eq. (8): r = σ_p(s) + σ_h(z) + c_r at every visited state
            r = event.action.policy_std + event.action.human_std + self._c_r
            self._alr_sum += float(np.nansum(r))
            self._alr_n += int(np.isfinite(r).sum())
        if event.update is not None:
            given = np.isfinite(event.update.rate)
            r = event.update.rate[given]
            self._sum += float(np.sum(r))
            self._n += r.size
            self.corrections += r.tolist()
            if self._c_r is not None:  # σ_p² + σ_h² at the corrections: eq. (8) with variances for deviations
                var = event.action.policy_std[given] ** 2 + event.action.human_std[given] ** 2
                self._var_sum += float(np.nansum(var))

    @property
    def correction_variance(self) -> float:
        """The mean σ_p² + σ_h² over the corrections (NaN without an adaptive rate)."""
        return self._var_sum / len(self.corrections) if self.corrections and self._c_r is not None else float("nan")

    @property
    def step_alr(self) -> float:
        """The mean ALR over every step of the session (NaN without an adaptive rate)."""
        return self._alr_sum / self._alr_n if self._alr_n else float("nan")

    def on_episode_end(self, record: EpisodeRecord) -> None:
        self.per_episode.append(self._sum / self._n if self._n else float("nan"))
        self._sum = self._n = 0.0
        wrong = self.oracle.wrong_actions
        self.gamma.append(self.oracle.asked_probability / wrong if wrong else float("nan"))


_SETTINGS: dict[str, dict] = {}


def run_settings(run: Run) -> dict:
    """The learner's settings the run starts from: its preset's values with its overrides, as JSON.

    Stored with each run and compared when a sweep resumes: a run key names its preset ("tuned"), not the
    preset's values, so a folder resumed after a preset changed would otherwise mix old and new results.
    """
    cell = json.dumps([run.env, run.learner, run.preset, run.overrides])  # overrides may hold lists
    if cell not in _SETTINGS:
        config = make_learner(run.learner, run.env, variant=run.preset, **dict(run.overrides)).config
        _SETTINGS[cell] = json.loads(json.dumps(asdict(config)))
    return _SETTINGS[cell]


def _evaluation(run: Run) -> dict:
    """How a run's final policy is evaluated now (a stored run evaluated otherwise runs again)."""
    return {"episodes": EVAL_EPISODES, "seed": EVAL_SEED + run.seed}


def _settings_or_none(run: Run) -> dict | None:
    """``run_settings``, or None where the run cannot be set up (it then runs again and reports why)."""
    try:
        return run_settings(run)
    except Exception:  # noqa: BLE001  (an unknown setting, a bad value: the run's own error says which)
        return None


def execute(run: Run) -> dict:
    """Teach and evaluate one run (in a worker process)."""
    rates: list[_Rates] = []

    def observers(oracle: OracleTeacher) -> list[Observer]:
        rates.append(_Rates(oracle, every_step=run.study == "active-learning"))  # only the ablation reports it
        return rates

    result = oracle_session(
        run.env, run.learner, feedback_rate=run.feedback_rate, error_rate=run.error_rate, seed=run.seed,
        episodes=None if run.total_steps else run.episodes, eval_episodes=EVAL_EPISODES, eval_seed=EVAL_SEED + run.seed,
        variant=run.preset, overrides=dict(run.overrides), active_learning=run.active_learning,
        feedback_rates=run.feedback_rates, observers=observers, correction_budget=run.correction_budget,
        teacher_model=run.teacher_model, total_steps=run.total_steps or None,
    )
    r_max = result.learner.learning_rate_range()[1]
    per_episode, gamma = rates[0].per_episode, rates[0].gamma
    return {
        "run": asdict(run),
        "key": run.key,
        "settings": run_settings(run),
        "evaluation": {"episodes": EVAL_EPISODES, "seed": EVAL_SEED + run.seed},
        "seconds": result.seconds,
        "eval_return": float(np.mean(result.eval_returns)),
        "eval_returns": result.eval_returns.tolist(),
        "rate_range": list(result.learner.learning_rate_range()),
        "correction_rates": [round(x, 6) for x in rates[0].corrections],
        "step_alr": rates[0].step_alr,
        "correction_variance": rates[0].correction_variance,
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


REQUIRED = ("run", "key", "eval_return", "eval_returns", "episodes", "rate_range")
"""The fields every stored run has; a file without them (e.g. ``{}``) is run again."""


def load_result(path: Path, key: str | None = None) -> dict | None:
    """A stored run's results, or None if the file is unreadable, half-written or malformed (or for another key)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or any(k not in data for k in REQUIRED):
        return None
    if not isinstance(data["run"], dict) or not isinstance(data["episodes"], list):
        return None
    if key is not None and data["key"] != key:
        return None
    return data


def load_results(out: Path) -> dict[str, dict]:
    """Every well-formed run stored under ``out/runs`` by key (the malformed ones are skipped)."""
    results = {}
    for path in sorted((out / "runs").glob("*.json")):
        data = load_result(path, path.stem)
        if data is not None:
            results[path.stem] = data
    return results


def run_sweep(
    runs: list[Run],
    out: Path,
    jobs: int,
    progress: Callable[[int, int, dict | None], None] | None = None,
    stop: Callable[[], bool] | None = None,
    backend: Backend | None = None,
    notice: Callable[[str], None] | None = None,
) -> dict[str, dict]:
    """Run what is not done yet in ``out/runs``, ``jobs`` at a time; returns every run's results by key.

    A stored run is done if it is well formed, was made with the settings its preset gives now (``run_settings``)
    and evaluated as runs are now (``EVAL_EPISODES`` episodes from ``EVAL_SEED`` + seed); a run stored without
    its settings is taken as it is. The others run again.

    Args:
        runs: the runs of the sweep.
        out: the sweep's folder; each run's results are stored by this driver as ``out/runs/KEY.json``.
        jobs: parallel processes of the default backend.
        progress: called with (done, total, None) before the first run and (done, total, result) after each.
        stop: checked after each run; True cancels what has not started.
        backend: where the runs execute (default: a local process pool of ``jobs`` workers).
        notice: told in one line how many stored runs had other settings (and run again).
    """
    store = out / "runs"
    store.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    todo = []
    stale: dict[str, int] = {}
    for run in runs:
        path = store / f"{run.key}.json"
        if path.is_file():
            data = load_result(path, run.key)
            # "evaluation" came later than "settings": a run stored with settings but without it is evaluated anew
            if data is not None and "settings" in data and (data["settings"] != _settings_or_none(run)
                                                            or data.get("evaluation") != _evaluation(run)):
                cell = f"{run.env} {run.learner} ({run.preset})"
                stale[cell] = stale.get(cell, 0) + 1
                data = None
            if data is not None:
                results[run.key] = data
                continue
            path.unlink()  # half-written, malformed (e.g. ``{}``) or made with other settings: run it again
        todo.append(run)
    if stale and notice:
        cells = ", ".join(f"{n} of {cell}" for cell, n in stale.items())
        notice(f"{sum(stale.values())} stored run(s) were made with other settings than the presets give now, or "
               f"evaluated otherwise ({cells}): running them again")
    done = len(runs) - len(todo)
    if progress:
        progress(done, len(runs), None)
    if not todo:
        return results
    # Long runs first, so that the last minutes are not spent waiting on one Lunar Lander run.
    todo.sort(key=lambda r: -(r.episodes * (TASKS[r.env].episode_cost if r.env in TASKS else 1.0)))
    failures: list[str] = []
    backend = backend or LocalBackend(jobs)
    outcomes = backend.map_unordered(execute, todo, stop=stop)  # a pool drains: the running runs are kept
    try:
        for run, result, error in outcomes:
            if error is not None:  # one broken run must not lose the others: report, go on
                failures.append(f"{run.key}: {type(error).__name__}: {error}")
                continue
            # Whole or not at all (a full disk: one line naming the file; the runs stored before it stay).
            write_file(store / f"{run.key}.json", json.dumps(result), "a run's results")
            results[run.key] = result
            done += 1
            if progress:
                progress(done, len(runs), result)
            if stop and stop() and not backend.drains:
                break
    finally:
        outcomes.close()  # cancels what has not finished
    if failures:
        raise SweepError(f"{len(failures)} of {len(todo)} runs failed (the rest are stored in {store}): "
                         + "; ".join(failures[:3]))
    return results
