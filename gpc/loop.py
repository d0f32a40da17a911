"""The teaching loop: env → learner.act → teacher.advise → learner.correct, with observers watching.

``teach`` is the only place that steps an environment. Observers (the dashboard, the progress bar, result
writers) receive events and never change what happens: the same seed gives the same ``History``, bit for
bit, with or without them.
"""

from __future__ import annotations

import gc
import itertools
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from gpc.protocols import Action, Learner, SessionControl, Teacher, Update

__all__ = [
    "CorrectionRecord",
    "EpisodeRecord",
    "History",
    "Observer",
    "SessionInfo",
    "StepEvent",
    "episode_seed",
    "evaluate",
    "teach",
]


RESET_ROLES = {False: 0, True: 2}
"""The ``episode_seed`` role of an episode's reset: teaching (False) and evaluating (True); the teacher's is 1."""


def episode_seed(seed: int, episode: int, role: int = 0) -> int:
    """A reproducible 32-bit seed for one episode and role (0: env, 1: teacher, 2: evaluation)."""
    return int(np.random.SeedSequence([int(seed), int(episode), int(role)]).generate_state(1)[0])


@dataclass(frozen=True)
class SessionInfo:
    """What observers learn at the start of a session.

    ``episodes``: at most this many episodes; None runs until the step budget ``total_steps`` is spent.
    ``evaluation``: the episodes are reset as ``evaluate`` resets them (a policy watched without feedback).
    ``total_steps``: the session's budget in steps over all episodes (None: no budget).
    """

    env: gym.Env
    learner: Learner
    teacher: Teacher
    episodes: int | None
    seed: int
    evaluation: bool = False
    total_steps: int | None = None


@dataclass(frozen=True)
class StepEvent:
    """One step of the loop.

    Attributes:
        episode: the episode index (0-based).
        step: the global step index over the whole session.
        t: the step index within the episode.
        state: the state the action was taken in ``(d,)``.
        action: what the learner did (with its uncertainties).
        h: the teacher's feedback ``(k,)``.
        update: what the correction changed, or None when h is all zeros.
        reward: the reward the env returned.
        next_state: the state after the step.
        done: whether the episode ended with this step.
        sources: who gave each dimension's feedback ("oracle", "person" or ""), when the teacher says.
    """

    episode: int
    step: int
    t: int
    state: np.ndarray
    action: Action
    h: np.ndarray
    update: Update | None
    reward: float
    next_state: np.ndarray
    done: bool
    sources: tuple[str, ...] = ()


@dataclass(frozen=True)
class CorrectionRecord:
    """One correction: where and how the teacher corrected, and the learning rate it caused."""

    episode: int
    step: int
    state: np.ndarray
    action: np.ndarray
    h: np.ndarray
    rate: np.ndarray
    sources: tuple[str, ...] = ()


@dataclass(frozen=True)
class EpisodeRecord:
    """The summary of one episode.

    Attributes:
        episode: its index.
        ret: the return (sum of rewards).
        steps: its length.
        corrections: corrections per action dimension ``(k,)``.
        feedback_steps: steps with any feedback.
        dictionary_size: the policy's dictionary size at the end.
        mean_rate: the mean learning rate over its corrections (NaN without corrections).
        wall_time: seconds it took.
        interrupted: True when the session was stopped during this episode.
        late_steps: with real-time pacing, steps that fell more than a frame behind (the loop then drops the
            lag instead of drifting).
        cut_by_budget: True when the session's step budget ended this episode before the env did (its return
            covers only part of an episode).
    """

    episode: int
    ret: float
    steps: int
    corrections: np.ndarray
    feedback_steps: int
    dictionary_size: int
    mean_rate: float
    wall_time: float
    interrupted: bool = False
    late_steps: int = 0
    cut_by_budget: bool = False

    @property
    def feedback_rate(self) -> float:
        """The fraction of steps that received feedback."""
        return self.feedback_steps / self.steps if self.steps else 0.0


@dataclass
class History:
    """Everything a session produced, in order."""

    episodes: list[EpisodeRecord] = field(default_factory=list)
    corrections: list[CorrectionRecord] = field(default_factory=list)
    interrupted: bool = False
    budget_spent: bool = False
    """True when the step budget (``teach(total_steps=...)``) ended the session."""
    step_intervals: list[float] = field(default_factory=list)
    """With real-time pacing: the wall seconds between consecutive ``env.step`` calls (how regular the pace was)."""
    action_lateness: list[float] = field(default_factory=list)
    """With real-time pacing: how many seconds after its deadline each ``env.step`` came, in order (what a person
    sees: each state is held for one period, then the action chosen for it moves the environment on)."""

    @property
    def returns(self) -> np.ndarray:
        """The return of every episode."""
        return np.array([e.ret for e in self.episodes])

    @property
    def action_lateness_ms(self) -> dict[str, float] | None:
        """The lateness of the actions in milliseconds: its median ``p50``, ``p99`` and ``max`` (None unpaced)."""
        return _percentiles_ms(self.action_lateness)


class Observer:
    """Base class for observers; override the events you need. Observers must not change the learner."""

    def on_session_start(self, info: SessionInfo) -> None:
        """Before the first episode."""

    def on_episode_start(self, episode: int, state: np.ndarray) -> None:
        """After the env is reset."""

    def on_step(self, event: StepEvent) -> None:
        """After every step (and after the learner's update, if any)."""

    def on_wait(self) -> None:
        """With real-time pacing: the next action is chosen and the loop waits for its deadline (every step).

        What an observer does here is done while the loop has nothing to do, instead of while it acts or learns
        (a process fed from here competes with the loop's O(N²) work for memory bandwidth less).
        """

    def on_episode_end(self, record: EpisodeRecord) -> None:
        """When an episode ends (or is interrupted)."""

    def on_session_end(self, history: History) -> None:
        """After the last episode, however the session ended."""


def teach(
    env: gym.Env,
    learner: Learner,
    teacher: Teacher,
    episodes: int | None,
    seed: int = 0,
    observers: Sequence[Observer] = (),
    stop: Callable[[], bool] | None = None,
    max_steps: int | None = None,
    fps: float | None = None,
    evaluation: bool = False,
    total_steps: int | None = None,
) -> History:
    """Run a teaching session.

    Args:
        env: a gymnasium environment with a Box action space.
        learner: the learner (GPC, GPC-NS or COACH).
        teacher: the teacher (``gpc.Teacher``): it advises on every step and steers the session through its
            ``control`` (pause, end the episode, end the session), as the keyboard's Space, Backspace and Escape do.
        episodes: how many episodes (≥ 0); None: as many as the step budget ``total_steps`` allows.
        seed: seeds every episode's reset and the teacher's generator.
        observers: receive the session's events.
        stop: polled after every step; when it returns True the session ends after that step.
        max_steps: an optional cap on each episode's length (beyond the env's own time limit).
        fps: pace the loop in real time at this many steps per second (for a person); None runs flat out. Each
            state is held for one period: the next action is chosen and the last correction learned from in that
            time, and ``env.step`` is called at the period's end (``History.action_lateness`` says how late).
        evaluation: reset each episode as ``evaluate(env, learner, episodes, seed)`` does, for watching an
            evaluation through the loop (with a teacher that gives no feedback, the returns are ``evaluate``'s).
        total_steps: a budget in steps over the whole session (≥ 1): the episode under way when it is spent ends
            there (``EpisodeRecord.cut_by_budget``) and so does the session (``History.budget_spent``). A person's
            time is the unit a teaching method is judged by, and episodes are a poor measure of it: an untaught
            Lunar Lander crashes within seconds, a taught one flies for twenty.

    Objects that exist when the session starts are kept out of garbage collection until it ends
    (``gc.freeze`` and ``gc.unfreeze``), so that collections during the session only walk its own objects.

    Returns:
        The ``History`` of the session; ``history.interrupted`` tells whether ``stop`` ended it.
    """
    if episodes is None and total_steps is None:
        raise ValueError("teach needs a number of episodes, a step budget (total_steps) or both")
    if episodes is not None and episodes < 0:
        raise ValueError(f"the number of episodes must be zero or more, got {episodes}")
    if total_steps is not None and (isinstance(total_steps, bool) or int(total_steps) != total_steps
                                    or total_steps < 1):
        raise ValueError(f"the step budget must be a whole number of at least 1, got {total_steps!r}")
    history = History()
    info = SessionInfo(env=env, learner=learner, teacher=teacher, episodes=episodes, seed=seed, evaluation=evaluation,
                       total_steps=total_steps)
    role = RESET_ROLES[evaluation]
    _emit(observers, "on_session_start", info)
    global_step = 0
    period = 1.0 / fps if fps else 0.0
    last_step: float | None = None

    control = teacher.control

    def should_stop() -> bool:
        return bool((stop and stop()) or control.end_session)

    # Every step allocates small objects, and each full collection would walk every object that the imports
    # and the set-up created (over 10⁵ with Rerun and Box2D loaded). Frozen, they are left out of collections
    # for the session (gc.freeze).
    gc.freeze()
    try:
        for episode in itertools.count() if episodes is None else range(episodes):
            if total_steps is not None and global_step >= total_steps:
                break
            state, _ = env.reset(seed=episode_seed(seed, episode, role))
            teacher.reset(episode_seed(seed, episode, 1))
            control.end_episode = False
            learner.new_episode()  # e.g. COACH's credit assigner must not reach into the last episode
            _emit(observers, "on_episode_start", episode, state)
            started = time.perf_counter()
            ret, t, feedback_steps = 0.0, 0, 0
            corrections = np.zeros(learner.action_low.size, dtype=int)
            rates: list[float] = []
            done = stopped = cut = False
            late = 0
            # Each state is held for one period, the first one too: its action is due one period after it appeared.
            deadline = time.perf_counter() + period
            while not done:
                if control.paused:
                    stopped = _wait_while_paused(control, should_stop)
                    deadline = time.perf_counter() + period
                    last_step = None  # a pause is not an interval between steps
                    if stopped:
                        break
                # The work of choosing the action and of learning from the last one is done in the period the state
                # is held for, so that the action reaches the environment on time whatever the dictionary's size.
                action = learner.act(state)
                if period:
                    _emit(observers, "on_wait")
                    wait = deadline - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                # The teacher is asked last, at the deadline: a person's key is read as late as it can be.
                feedback = teacher.advise(state, action)
                h = np.asarray(feedback.h, dtype=int).reshape(-1)
                if h.any():
                    state = np.array(state)  # an env may write its next state into the array it returned
                if period:
                    now = time.perf_counter()
                    history.action_lateness.append(now - deadline)
                    if last_step is not None:
                        history.step_intervals.append(now - last_step)
                    last_step = now
                    if now - deadline > period:  # more than a frame behind: drop the lag rather than drift
                        late += 1
                        deadline = now
                    deadline += period
                next_state, reward, terminated, truncated, _ = env.step(action.action.astype(env.action_space.dtype))
                # Alg. 2 executes the action chosen before the feedback, so the update can follow the step: the
                # learner sees the same calls in the same order (act, then correct, then the next act) as if it
                # came first, and learns the same, bit for bit.
                update = None
                sources: tuple[str, ...] = ()
                if h.any():
                    sources = tuple(feedback.sources)
                    update = learner.correct(state, action.action, h)
                    feedback_steps += 1
                    corrections += h != 0
                    rates.extend(update.rate[h != 0].tolist())
                    history.corrections.append(
                        CorrectionRecord(episode, global_step, np.array(state), action.action.copy(), h.copy(),
                                         update.rate.copy(), sources)
                    )
                ret += float(reward)
                t += 1
                stopped = should_stop()
                cut = total_steps is not None and global_step + 1 >= total_steps and not (terminated or truncated)
                done = (terminated or truncated or stopped or cut or control.end_episode
                        or (max_steps is not None and t >= max_steps))
                _emit(observers, "on_step", StepEvent(episode, global_step, t - 1, np.asarray(state), action, h,
                                                      update, float(reward), np.asarray(next_state), done, sources))
                state = next_state
                global_step += 1
            record = EpisodeRecord(
                episode=episode, ret=ret, steps=t, corrections=corrections, feedback_steps=feedback_steps,
                dictionary_size=learner.dictionary_size(), mean_rate=float(np.mean(rates)) if rates else float("nan"),
                wall_time=time.perf_counter() - started, interrupted=stopped, late_steps=late,
                cut_by_budget=cut and not stopped,
            )
            history.episodes.append(record)
            _emit(observers, "on_episode_end", record)
            if stopped:
                history.interrupted = True
                break
        history.budget_spent = total_steps is not None and global_step >= total_steps
    finally:
        try:
            _emit(observers, "on_session_end", history)
        finally:
            gc.unfreeze()
    return history


def evaluate(env: gym.Env, learner: Learner, episodes: int = 10, seed: int = 10_000) -> np.ndarray:
    """Returns of the learner's policy without feedback, on episodes seeded apart from training's."""
    returns = np.empty(episodes)
    for episode in range(episodes):
        state, _ = env.reset(seed=episode_seed(seed, episode, RESET_ROLES[True]))
        ret, done = 0.0, False
        while not done:
            action = learner.act(state).action
            state, reward, terminated, truncated, _ = env.step(action.astype(env.action_space.dtype))
            ret += float(reward)
            done = terminated or truncated
        returns[episode] = ret
    return returns


def _percentiles_ms(seconds: list[float]) -> dict[str, float] | None:
    """p50, p99 and the largest of durations in seconds, in milliseconds (None for none)."""
    if not seconds:
        return None
    ms = np.asarray(seconds, dtype=np.float64) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)), "max": float(ms.max())}


def _wait_while_paused(control: SessionControl, should_stop: Callable[[], bool]) -> bool:
    """Sleep while the teacher holds the session paused; True if the session was ended meanwhile."""
    while control.paused:
        if should_stop():
            return True
        time.sleep(0.02)
    return should_stop()


def _emit(observers: Iterable[Observer], name: str, *args: object) -> None:
    for observer in observers:
        getattr(observer, name)(*args)
