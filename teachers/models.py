"""Teacher models: an oracle that errs the way people do, one small model at a time.

The paper's oracle (Sec. IV-A) is a perfect observer: it judges the state the agent is in now and errs only by a
random sign flip. People react late (TAMER's credit assignment, Knox & Stone 2009, models a window of about
0.2–0.6 s), miss moments, tire, cannot tell a small error from none, lean one way, correct one key at a time and
press again when a correction seems too small (the paper, Sec. V-C), hold a key down while an error lasts, and
anticipate where the state is going (the paper, Sec. V-C: "humans anticipate to the consequences of the provided
feedback"). Each of these is a small frozen object here; ``ModelledTeacher`` composes any of them on top of an
``OracleTeacher``:

    teacher = ModelledTeacher(oracle, [Delay(0.3, sd=0.1), Lapse(0.1)], fps=50, seed=0)

One step of ``ModelledTeacher.advise`` (per action dimension j, with the oracle's reference a* and range w_j):

1. perceive: the error the teacher sees is e_j = a*_j(ŝ) + b_j·w_j − a_j (``Bias``), plus Gaussian noise of
   standard deviation σ·w_j (``Threshold``); without a threshold model the oracle's dead-zone δ decides. ŝ is
   the state now, or with ``Anticipate`` where the state is heading: s + n·(s − s_prev), n the anticipation in
   steps (the last step's change carried on for S seconds);
2. decide: correct where |perceived e_j| > δ_j, with the oracle's γ (or active-learning q), times the fatigue
   factor 2^(−n/half-life) (``Fatigue``), unless the step is lapsed (``Lapse``); flip with the oracle's e;
   with ``Hold``, a decided correction presses a key that stays down while the perceived error keeps its sign
   beyond δ_j, and the held key corrects again every ``round(fps / rate)`` steps;
3. ``OneDimension``: of the corrected dimensions keep the one with the largest |e_j|/w_j;
4. ``Repeat``: where |e_j| > size·w_j the press is repeated on the next presses − 1 steps;
5. ``Delay``: the feedback arrives d steps later, d = round(max(0, N(mean, sd²))·fps) drawn per correction (per
   press for a held key: its repeats and its release come as late as its press);
   what arrives at the same step is merged (the latest wins per dimension), and a reset drops what is pending.

Every draw comes from one generator, reseeded by ``reset(seed)``; a fixed number of numbers is drawn every step,
so the stream, and every model's behaviour, does not depend on what the learner does.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from gpc.protocols import Action, Feedback
from gpc.settings import Integer, Real, check
from teachers.oracle import OracleTeacher

__all__ = [
    "Anticipate",
    "Bias",
    "Delay",
    "Fatigue",
    "Hold",
    "Lapse",
    "ModelledTeacher",
    "OneDimension",
    "Repeat",
    "TeacherModel",
    "Threshold",
    "psychometric_wrong_sign",
]

_NONNEG = Real(0.0, None)
_POSITIVE = Real(0.0, None, low_open=True)


@dataclass(frozen=True)
class Delay:
    """Reaction delay: feedback arrives ``mean`` seconds (± ``sd``) after the moment it judges.

    Attributes:
        mean: the mean delay in seconds.
        sd: the standard deviation in seconds (0: a fixed delay); draws below 0 are taken as 0.
    """

    mean: float = 0.3
    sd: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", check("the delay", self.mean, _NONNEG))
        object.__setattr__(self, "sd", check("the delay's spread (jitter)", self.sd, _NONNEG))

    def steps(self, normal: float, fps: float) -> int:
        """The delay in steps for a standard-normal draw ``normal`` at ``fps`` steps per second."""
        return int(round(max(0.0, self.mean + self.sd * normal) * fps))


@dataclass(frozen=True)
class Lapse:
    """Missed moments: each step the teacher would correct is skipped with ``probability``."""

    probability: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "probability", check("the lapse probability", self.probability, Real(0.0, 1.0)))


@dataclass(frozen=True)
class Fatigue:
    """Tiring: the feedback rate is multiplied by 2^(−n / half_life) after n corrections given."""

    half_life: float = 200.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "half_life", check("the fatigue half-life", self.half_life, _POSITIVE))

    def factor(self, given: int) -> float:
        """The rate multiplier after ``given`` corrections."""
        return 2.0 ** (-given / self.half_life)


@dataclass(frozen=True)
class Threshold:
    """Perception: the teacher sees the error plus noise of sd ``sigma`` (a fraction of the action's range).

    It corrects where the perceived error is beyond the dead-zone and in the perceived direction, so the
    chance of a wrong sign grows as |a − a*| shrinks (a probit psychometric function, see
    ``psychometric_wrong_sign``) instead of a hard dead-zone with a flat error rate.
    """

    sigma: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma", check("the perception threshold", self.sigma, _POSITIVE))


@dataclass(frozen=True)
class Bias:
    """A leaning teacher: the reference is shifted by ``shift`` times each action's range (sign: direction)."""

    shift: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "shift", check("the bias", self.shift, Real(-1.0, 1.0)))


@dataclass(frozen=True)
class OneDimension:
    """One key at a time: of the dimensions the teacher would correct, only the most wrong one is corrected."""


@dataclass(frozen=True)
class Repeat:
    """Repeated presses: where |a − a*| exceeds ``size`` times the range, the press is given ``presses`` times.

    Attributes:
        size: the error (a fraction of the action's range) beyond which the teacher presses again.
        presses: how many presses in all, on consecutive steps.
    """

    size: float = 0.25
    presses: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "size", check("the repeat size", self.size, _NONNEG))
        object.__setattr__(self, "presses", check("the number of presses", self.presses, Integer(1, 100)))


@dataclass(frozen=True)
class Anticipate:
    """A teacher who judges where the state is heading: ``seconds`` ahead along the last step's change.

    People watching a controlled system correct for what is about to happen, not only for what is; a person who
    reacts ``d`` seconds late and anticipates about as far ahead corrects, when the correction arrives, the state
    the agent is then in (the paper's human teachers, Sec. V-C, taught plain GPC that way). The extrapolation is
    the simplest predictor a person has: the motion of the last step carried on.
    """

    seconds: float = 0.3

    def __post_init__(self) -> None:
        object.__setattr__(self, "seconds", check("the anticipation (seconds ahead)", self.seconds, _NONNEG))


@dataclass(frozen=True)
class Hold:
    """A held key: a decided correction stays pressed while the error lasts, correcting ``rate`` times a second.

    The keyboard teacher repeats a held key at ``--correction-hz`` (10 per second by default); a person releases it
    once the action looks right (or wrong the other way), as late as they pressed it.
    """

    rate: float = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate", check("the held key's repeat rate (per second)", self.rate, _POSITIVE))


TeacherModel = Delay | Lapse | Fatigue | Threshold | Bias | OneDimension | Repeat | Anticipate | Hold


def psychometric_wrong_sign(error: float, sigma: float, delta: float) -> tuple[float, float]:
    """The ``Threshold`` model's chances at a true error ``error``: (corrects at all, wrong sign given it corrects).

    With perceived error e + σ·z, the teacher corrects where |e + σ·z| > δ; the sign is wrong where
    e + σ·z lies beyond δ on the other side: P = Φ((−|e| − δ)/σ), and right with Φ((|e| − δ)/σ).
    """
    def phi(x: float) -> float:
        return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))

    wrong = phi((-abs(error) - delta) / sigma)
    right = phi((abs(error) - delta) / sigma)
    total = wrong + right
    return total, (wrong / total if total > 0 else 0.5)


class ModelledTeacher:
    """An oracle with teacher models on top (see the module's docstring for the order they act in).

    Args:
        oracle: the oracle whose reference, dead-zone δ, feedback rate γ (or active learning), error rate e and
            action bounds are used; its own ``advise`` is not called.
        models: any of ``Delay``, ``Lapse``, ``Fatigue``, ``Threshold``, ``Bias``, ``OneDimension``, ``Repeat``,
            at most one of each.
        fps: the session's pacing in steps per second (turns the delay's seconds into steps).
        seed: seeds the generator; ``reset(seed)`` reseeds it per episode.

    Attributes:
        given: how many corrections (steps with any h ≠ 0) the teacher has decided on over the session (what
            fatigue counts).
        delays: every drawn delay in steps, in order (for inspection and tests).
    """

    def __init__(self, oracle: OracleTeacher, models: Iterable[TeacherModel] = (), fps: float = 50.0,
                 seed: int | None = 0) -> None:
        self.oracle = oracle
        models = tuple(models)
        kinds = [type(m) for m in models]
        for kind in set(kinds):
            if kinds.count(kind) > 1:
                raise ValueError(f"at most one {kind.__name__} model, got {kinds.count(kind)}")
        for m in models:
            if not isinstance(m, TeacherModel):
                raise TypeError(f"not a teacher model: {m!r}")
        self.models = models
        self.fps = check("the pacing (steps per second)", fps, _POSITIVE)
        self._by_kind = {type(m): m for m in models}
        self.control = oracle.control
        self.given = 0
        self.delays: list[int] = []
        self._width = np.asarray(oracle.action_range, dtype=np.float64)
        self._rng = np.random.default_rng(seed)
        self._pending: dict[int, np.ndarray] = {}
        self._step = 0
        self._previous: np.ndarray | None = None  # the state of the step before (Anticipate)
        self._held = np.zeros(self._width.size, dtype=int)  # the key held per dimension (Hold): ±1, 0 for none
        self._held_since = np.zeros(self._width.size, dtype=int)
        self._held_delay = np.zeros(self._width.size, dtype=int)

    def model(self, kind: type) -> TeacherModel | None:
        """The model of one kind (e.g. ``Delay``), or None."""
        return self._by_kind.get(kind)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: the oracle's schedule advances, pending feedback is dropped, the generator reseeds."""
        self.oracle.reset(seed)
        self._pending.clear()
        self._step = 0
        self._previous = None
        self._held[:] = 0
        if seed is not None:
            # A stream of its own (not the oracle's), derived from the episode's seed.
            self._rng = np.random.default_rng([seed, 16])

    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        """The feedback that arrives at this step (judged on this step or, with a delay, an earlier one)."""
        oracle = self.oracle
        a = np.asarray(action.action, dtype=np.float64).reshape(-1)
        target = np.asarray(oracle.reference(self._judged(state)), dtype=np.float64).reshape(-1)
        if target.shape != a.shape:
            raise ValueError(f"the reference returned an action of shape {target.shape}, expected {a.shape}")
        k = a.size
        width = self._width
        # A fixed number of draws every step: ask, flip, lapse and noise per dimension, one delay.
        rng = self._rng
        ask, flip, lapse, noise = rng.random(k), rng.random(k), rng.random(k), rng.standard_normal(k)
        delay_draw = float(rng.standard_normal())

        bias = self._by_kind.get(Bias)
        error = target - a + (bias.shift * width if bias is not None else 0.0)
        threshold = self._by_kind.get(Threshold)
        perceived = error + noise * threshold.sigma * width if threshold is not None else error
        wrong = np.abs(perceived) > oracle.delta
        if oracle.active_learning:
            probability = np.nan_to_num(np.asarray(action.query_probability, dtype=np.float64), nan=0.0)
        else:
            probability = np.full(k, oracle.schedule.at(max(oracle.episode, 0)))
        fatigue = self._by_kind.get(Fatigue)
        if fatigue is not None:
            probability = probability * fatigue.factor(self.given)
        oracle.wrong_actions += int(wrong.sum())
        oracle.asked_probability += float(np.sum(np.clip(probability, 0.0, 1.0)[wrong]))
        corrects = wrong & (ask < probability)
        lapsed = self._by_kind.get(Lapse)
        if lapsed is not None:
            corrects &= lapse >= lapsed.probability
        h = np.where(corrects, np.sign(perceived), 0.0).astype(int)
        h = np.where(flip < oracle.error_rate, -h, h)
        if self._by_kind.get(OneDimension) is not None and np.count_nonzero(h) > 1:
            keep = int(np.argmax(np.where(h != 0, np.abs(error) / width, -np.inf)))
            h = np.where(np.arange(k) == keep, h, 0)
        hold = self._by_kind.get(Hold)
        if hold is not None:
            h = self._hold(h, perceived, hold, delay_draw)
        elif h.any():
            self.given += 1
            self._schedule(h, error, width, delay_draw)
        arrived = self._pending.pop(self._step, None)
        self._step += 1
        if arrived is None:
            return Feedback(np.zeros(k, dtype=int))
        return Feedback(arrived, tuple("oracle" if x else "" for x in arrived))

    def close(self) -> None:
        """Close the oracle."""
        self.oracle.close()

    # ------------------------------------------------------------------ internals
    def _judged(self, state: np.ndarray) -> np.ndarray:
        """The state the teacher judges: the state now, or where it is heading (``Anticipate``)."""
        anticipate = self._by_kind.get(Anticipate)
        if anticipate is None:
            return state
        now = np.asarray(state, dtype=np.float64)
        ahead = now if self._previous is None else now + anticipate.seconds * self.fps * (now - self._previous)
        self._previous = now.copy()
        return ahead

    def _hold(self, pressed: np.ndarray, perceived: np.ndarray, hold: Hold, delay_draw: float) -> np.ndarray:
        """Keys held down while the perceived error keeps their sign; a held key corrects at its repeat rate.

        Returns the new presses (what fatigue counts); what the held keys correct is scheduled here.
        """
        delta = self.oracle.delta
        interval = max(1, int(round(self.fps / hold.rate)))
        # A held key is let go once the error no longer points its way beyond the dead-zone.
        self._held[(self._held != 0) & (np.sign(perceived) * self._held * (np.abs(perceived) > delta) <= 0)] = 0
        new = (self._held == 0) & (pressed != 0)
        if new.any():
            self.given += 1
            delay = self._by_kind.get(Delay)
            d = delay.steps(delay_draw, self.fps) if delay is not None else 0
            self.delays.append(d)
            self._held[new], self._held_since[new], self._held_delay[new] = pressed[new], self._step, d
        due = (self._held != 0) & ((self._step - self._held_since) % interval == 0)
        for j in np.flatnonzero(due):
            press = np.zeros_like(pressed)
            press[j] = self._held[j]
            at = self._step + int(self._held_delay[j])
            merged = self._pending.get(at)
            self._pending[at] = press if merged is None else np.where(press != 0, press, merged)
        return np.where(new, pressed, 0)

    def _schedule(self, h: np.ndarray, error: np.ndarray, width: np.ndarray, delay_draw: float) -> None:
        delay = self._by_kind.get(Delay)
        d = delay.steps(delay_draw, self.fps) if delay is not None else 0
        self.delays.append(d)
        repeat = self._by_kind.get(Repeat)
        presses = np.where(np.abs(error) > repeat.size * width, repeat.presses, 1) if repeat is not None else None
        for i in range(int(presses.max()) if presses is not None else 1):
            press = h if presses is None else np.where(presses > i, h, 0)
            if not press.any():
                continue
            at = self._step + d + i
            merged = self._pending.get(at)
            self._pending[at] = press.copy() if merged is None else np.where(press != 0, press, merged)

