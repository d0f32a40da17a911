"""How late a teacher's corrections arrive, estimated by the learner from the session itself.

A person's correction reacts to what they saw a moment before it arrives (TAMER's credit assignment, Knox &
Stone 2009; COACH's credit assigner, Celemin & Ruiz-del-Solar 2019), and nobody tells the learner how long that
moment is. The learner can measure it: no one reacts to an episode before they have seen it, so the first
correction of an episode arrives no earlier than the teacher's reaction delay after the episode starts, and it
arrives at the delay plus the time the teacher takes to decide to correct.

``DelayEstimator`` fits that, by maximum likelihood on a grid, to the step of each episode's first correction
(the reaction-time measurement of psychophysics, with the episode's start as the stimulus). The model, per
episode: from its first step on the teacher decides to correct at each step with a probability q (one value per
session), a decision taken at step j arrives at j + D with D = round(max(0, N(μ, σ²))) drawn per decision, and
any step may carry a correction that reacts to nothing in particular with a small probability ε (a key still
held, a press in anticipation). The hazard of the first arrival at step k is then ε + q·F(k), F the delay's
distribution function, and an episode without a correction in its first ``horizon`` steps (or at all) is
censored there. The estimate is the most likely (μ, σ), the rate q profiled out. A first correction on the
episode's very first step is taken as a key pressed before the episode was seen and left out.

Everything is a function of the steps and corrections fed in, so a learner that is fed the same calls holds the
same estimate (replay stays exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

__all__ = ["DelayEstimate", "DelayEstimator"]

_SPREADS = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 11.0, 15.0])
"""The spreads σ (steps) of the grid."""
_RATES = np.array([0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.45, 0.65, 0.9])
"""The decision rates q of the grid."""
_STRAY = 1e-3
"""ε: the per-step chance of a correction that reacts to nothing in particular."""


@dataclass(frozen=True)
class DelayEstimate:
    """What the learner believes about the teacher's reaction delay, in steps.

    Attributes:
        steps: the estimated mean delay μ, in steps.
        spread: the estimated spread σ of the delay, in steps.
        episodes: how many episodes' first corrections the estimate rests on.
    """

    steps: float
    spread: float
    episodes: int


class DelayEstimator:
    """The teacher's reaction delay, from the step at which each episode's first correction arrives.

    Args:
        max_delay: the largest mean delay considered, in steps.

    Attributes:
        first: how many episodes had their first correction at each step ``(horizon + 1,)``.
        censored: how many episodes had none up to each step ``(horizon + 2,)`` (their length, capped).
    """

    def __init__(self, max_delay: int) -> None:
        self.max_delay = int(max_delay)
        self.horizon = 2 * self.max_delay + 30
        self.first = np.zeros(self.horizon + 1)
        self.censored = np.zeros(self.horizon + 2)
        self._step = 0
        self._seen = False  # this episode's first correction has been counted (or left out)
        self._estimate: DelayEstimate | None = None

    # ------------------------------------------------------------------ feeding
    def new_episode(self) -> None:
        """Close the episode under way (censored where it had no correction) and start counting anew."""
        if self._step and not self._seen:
            self.censored[min(self._step, self.horizon + 1)] += 1
            self._estimate = None
        self._step, self._seen = 0, False

    def step(self) -> None:
        """One step of the episode was acted."""
        self._step += 1

    def correction(self) -> None:
        """A correction arrived on the latest step acted."""
        if self._seen:
            return
        self._seen = True
        at = self._step - 1
        if at < 1:  # on the very first step: pressed before the episode could be seen
            return
        if at <= self.horizon:
            self.first[at] += 1
        else:
            self.censored[self.horizon + 1] += 1
        self._estimate = None

    # ------------------------------------------------------------------ reading
    @property
    def episodes(self) -> int:
        """Episodes whose first correction the estimate rests on."""
        return int(self.first.sum())

    def estimate(self) -> DelayEstimate | None:
        """The current estimate, or None before any episode's first correction has arrived."""
        if self._estimate is None and self.first.sum() > 0:
            self._estimate = self._fit()
        return self._estimate

    def state(self) -> dict[str, np.ndarray]:
        """What a policy file keeps of it (the counts; the estimate follows from them)."""
        return {"first": self.first.copy(), "censored": self.censored.copy(),
                "max_delay": np.array([self.max_delay])}

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray]) -> DelayEstimator:
        """The estimator ``state`` describes (its episode under way is not kept)."""
        estimator = cls(int(np.asarray(state["max_delay"]).reshape(-1)[0]))
        first, censored = np.asarray(state["first"], float), np.asarray(state["censored"], float)
        if first.shape != estimator.first.shape or censored.shape != estimator.censored.shape:
            raise ValueError("the delay estimator's counts do not fit its largest delay")
        estimator.first, estimator.censored = first.copy(), censored.copy()
        return estimator

    # ------------------------------------------------------------------ the fit
    def _fit(self) -> DelayEstimate:
        k = np.arange(self.horizon + 1, dtype=float)
        mu = np.arange(self.max_delay + 1, dtype=float)[:, None, None]
        sd = _SPREADS[None, :, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            spread = ndtr((k + 0.5 - mu) / np.where(sd > 0, sd, 1.0))
        cdf = np.where(sd > 0, spread, (k >= mu).astype(float))  # F(k) on the (μ, σ) grid: (M, S, K)
        hazard = np.clip(_STRAY + _RATES[None, None, :, None] * cdf[:, :, None, :], 1e-12, 1 - 1e-9)  # (M, S, Q, K)
        # survive[..., t]: log P(no arrival on steps 0 … t − 1)
        survive = np.concatenate([np.zeros(hazard.shape[:3] + (1,)), np.cumsum(np.log1p(-hazard), axis=-1)],
                                 axis=-1)
        loglik = (self.first * (survive[..., :-1] + np.log(hazard))).sum(-1) + (self.censored * survive).sum(-1)
        mu, sd = np.unravel_index(int(np.argmax(loglik.max(axis=2))), loglik.shape[:2])  # q profiled out
        return DelayEstimate(steps=float(mu), spread=float(_SPREADS[sd]), episodes=self.episodes)

    def __repr__(self) -> str:
        found = self.estimate()
        what = "no estimate yet" if found is None else f"{found.steps:g} steps (σ {found.spread:g})"
        return f"DelayEstimator(max_delay={self.max_delay}, {what}, {self.episodes} episodes)"


def steps_of(seconds: float, steps_per_second: float) -> int:
    """A delay in seconds as whole steps at a clock of ``steps_per_second``."""
    return int(math.floor(seconds * steps_per_second + 0.5))
