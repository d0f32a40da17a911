"""The paper's Sec. V claims as a table, and a verdict with statistics on each from a sweep's runs.

Every :class:`Claim` quotes the paper, names its section, the cells it needs and the comparison it implies.
:func:`judge` turns the per-seed results of those cells into a :class:`Verdict`: "held", "not held" or
"not evaluated" (with the reason: a cell this run did not include, or fewer than :data:`MIN_SEEDS` seeds).

The tests, with seeds as the unit of replication (each seed is one independent teaching session):

- superiority (A beats B): Welch's t, one-sided (``scipy.stats.ttest_ind(equal_var=False)``), with
  Mann–Whitney U reported beside it; held when p < :data:`ALPHA` and the mean difference is positive. Equal
  samples (a tie, e.g. both learners capped at Cart-Pole's 200) give p = 1: a tie is not a win.
- similarity within a stated margin m: TOST, two one-sided Welch tests of diff > −m and diff < m; held when
  both reject (p = the larger of the two).
- degradation (A loses more from e = 0 to e = 20 % than B, or a rate falls over the feedback instances):
  the difference of the two drops, a bootstrap test of the difference.
- convergence: episodes to the task's "solved" return (censored at episodes + 1 when never), a superiority
  test on the negated count (fewer is better).
- threshold: the mean is above (or below) a fixed value, a one-sample t-test.
- value (a number the paper reports, e.g. its mean learning rate): the mean lies within ±:data:`VALUE_TOLERANCE`
  of it (a fraction of the value), TOST with two one-sided one-sample t-tests.
- no gain (A achieves nothing over a baseline B, e.g. COACH over the untaught policy): the per-seed gain A − B
  (paired by seed) is below the task's similarity margin, a one-sided one-sample t-test.

Effect sizes are Hedges' g (the mean difference over the pooled sample sd, ddof = 1, bias-corrected; in the
metric's own direction, so for a count where fewer is better a positive g means A needed more); every
difference comes with a 95 % percentile bootstrap interval (seeded, so a rerun prints the same numbers).
A claim over several comparisons (e.g. "for every error rate") holds only when every one of them does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from gpc.envs import TASKS

__all__ = ["ALPHA", "CLAIMS", "KINDS", "MIN_SEEDS", "PAPER_MEAN_ALR", "TEACHER_CLAIMS", "VALUE_TOLERANCE", "Claim",
           "Comparison", "Verdict", "judge", "judge_all"]

ALPHA = 0.05
MIN_SEEDS = 3
BOOTSTRAP = 2000
KINDS = ("superiority", "similarity", "degradation", "convergence", "feedback", "threshold", "value", "no-gain")
VALUE_TOLERANCE = 0.25
"""How close a mean must come to a number the paper reports to reproduce it: ±25 % of the value. Wide enough for
another implementation's seeds and rounding; narrow enough to tell the paper's 0.04 from 0.02 or 0.15."""
PAPER_MEAN_ALR = {"i": 0.0386, "iii": 0.0374}
"""The paper's mean learning rates of the ablation's ALR cases (Sec. V-B)."""

CellKey = tuple[str, str, str, str, float, float]  # (study, env, learner, case, error rate, feedback rate)
Results = Mapping[CellKey, Sequence[dict]]


def robust(env: str, learner: str, error: float) -> CellKey:
    """The robustness study's cell at the paper's static γ = 5 %."""
    return ("robustness", env, learner, "", error, 0.05)


def rate_cell(learner: str, error: float) -> CellKey:
    """The learning-rate study's cell (Pendulum, γ = 5 %)."""
    return ("learning-rate", "pendulum", learner, "", error, 0.05)




def taught(env: str, learner: str, model: str) -> CellKey:
    """The teachers study's cell: ``learner`` on ``env`` under teacher model ``model`` (a case name)."""
    return ("teachers", env, learner, model, 0.0, TASKS[env].teacher_gamma)


def untaught(env: str) -> CellKey:
    """The robustness study's untaught policy on ``env`` (no episode taught: what every learner starts from)."""
    return ("robustness", env, "coach", "untaught", 0.0, 0.0)


def case(name: str) -> CellKey:
    """One of Table I's ablation cases (Cart-Pole, e = 10 %)."""
    return ("active-learning", "cartpole", "gpc", name, 0.1, 0.0)


# ------------------------------------------------------------------------------------------ metrics
def final_return(runs: Sequence[dict]) -> np.ndarray:
    """Per seed: the no-feedback evaluation return of the final policy."""
    return np.array([r["eval_return"] for r in runs], dtype=np.float64)


def training_return(runs: Sequence[dict]) -> np.ndarray:
    """Per seed: the mean training return over all episodes (the area under the learning curve)."""
    return np.array([np.mean([e["return"] for e in r["episodes"]]) for r in runs], dtype=np.float64)


def early_return(runs: Sequence[dict]) -> np.ndarray:
    """Per seed: the mean training return over the first third of the episodes (the "leading domain")."""
    out = []
    for r in runs:
        returns = [e["return"] for e in r["episodes"]]
        out.append(np.mean(returns[: max(1, len(returns) // 3)]))
    return np.array(out, dtype=np.float64)


def episodes_to_solved(runs: Sequence[dict]) -> np.ndarray:
    """Per seed: the first episode (1-based) whose training return reaches the solved return; episodes + 1 if never."""
    out = []
    for r in runs:
        returns = np.array([e["return"] for e in r["episodes"]])
        hit = np.flatnonzero(returns >= TASKS[r["run"]["env"]].solved)
        out.append(hit[0] + 1 if hit.size else returns.size + 1)
    return np.array(out, dtype=np.float64)


def episodes_to_takeoff(runs: Sequence[dict]) -> np.ndarray:
    """Per seed: the first episode (1-based) whose training return reaches half the solved return (the take-off).

    Episodes + 1 where it never does.
    """
    out = []
    for r in runs:
        returns = np.array([e["return"] for e in r["episodes"]])
        hit = np.flatnonzero(returns >= TASKS[r["run"]["env"]].solved / 2)
        out.append(hit[0] + 1 if hit.size else returns.size + 1)
    return np.array(out, dtype=np.float64)


def corrections(runs: Sequence[dict]) -> np.ndarray:
    """Per seed: the total number of corrections."""
    return np.array([sum(e["corrections"] for e in r["episodes"]) for r in runs], dtype=np.float64)


def mean_learning_rate(runs: Sequence[dict]) -> np.ndarray:
    """Per seed: the mean learning rate r over all corrections (not normalised)."""
    return np.array([np.mean(r["correction_rates"]) if r["correction_rates"] else np.nan for r in runs])


def variance_rate(runs: Sequence[dict]) -> np.ndarray:
    """Per seed: eq. (8) with the variances in place of the deviations, σ_p² + σ_h² + c_r, over the corrections.

    Our reading of the paper's mean ALR (docs/reproduction.md): what a GP library that returns variances gives.
    """
    return np.array([r["correction_variance"] + r["rate_range"][0] if r.get("correction_variance") is not None
                     else np.nan for r in runs], dtype=np.float64)


def rate_rise(runs: Sequence[dict]) -> np.ndarray:
    """Per seed: how much the normalised learning rate rises from the first to the last fifth of its instances."""
    return -rate_drop(runs)


def rate_drop(runs: Sequence[dict], window: int | None = None) -> np.ndarray:
    """Per seed: the normalised learning rate's fall from the first to the last fifth of its feedback instances.

    Args:
        runs: the seeds' results.
        window: use only the first ``window`` instances (so that two cells compare over the same instances).
    """
    out = []
    for r in runs:
        rates = np.asarray(r["correction_rates"], dtype=np.float64) / r["rate_range"][1]
        rates = rates[:window] if window else rates
        if rates.size < 5:
            out.append(np.nan)
            continue
        fifth = rates.size // 5
        out.append(float(np.mean(rates[:fifth]) - np.mean(rates[-fifth:])))
    return np.array(out, dtype=np.float64)


def _common_window(*groups: Sequence[dict]) -> int:
    return min(len(r["correction_rates"]) for g in groups for r in g)


# ------------------------------------------------------------------------------------------ the table
@dataclass(frozen=True)
class Comparison:
    """One statistical comparison within a claim.

    Attributes:
        kind: one of ``KINDS``.
        a: the cell that should win (or the only cell, for a threshold or a value).
        b: the cell it is compared with (for no gain: the baseline; unused for a threshold or a value).
        metric: per-seed values of a cell's runs; its name appears in the table.
        a2: for degradation: a's cell at the high error rate (a's drop = metric(a) − metric(a2)).
        b2: for degradation: b's cell at the high error rate.
        margin: for similarity and no gain: the margin; for a threshold: the value (see ``below``); for a value:
            the paper's number.
        below: for a threshold: the mean must lie below ``margin`` rather than above it.
        label: a short name for the evidence column.
    """

    kind: str
    a: CellKey
    b: CellKey | None
    metric: Callable[[Sequence[dict]], np.ndarray]
    a2: CellKey | None = None
    b2: CellKey | None = None
    margin: float = 0.0
    below: bool = False
    label: str = ""

    def cells(self) -> list[CellKey]:
        """The cells this comparison reads."""
        return [c for c in (self.a, self.b, self.a2, self.b2) if c is not None]


@dataclass(frozen=True)
class Claim:
    """One claim of the paper's Sec. V.

    Attributes:
        id: a short stable name.
        quote: the paper's words.
        section: where they stand.
        kind: the comparison the claim implies.
        comparisons: the tests; the claim holds when all of them do.
        cannot: a reason this reproduction can never test the claim (human teachers), or "".
        note: how the claim is read, where the quote alone does not say (shown beside it), or "".
    """

    id: str
    quote: str
    section: str
    kind: str
    comparisons: tuple[Comparison, ...] = ()
    cannot: str = ""
    note: str = ""

    def cells(self) -> list[CellKey]:
        """Every cell the claim needs."""
        seen: list[CellKey] = []
        for comparison in self.comparisons:
            seen += [c for c in comparison.cells() if c not in seen]
        return seen


def _every_error(env: str, a: str, b: str, metric: Callable, kind: str = "superiority", label: str = "",
                 errors: tuple[float, ...] = (0.0, 0.1, 0.2), margin: float = 0.0) -> tuple[Comparison, ...]:
    return tuple(Comparison(kind, robust(env, a, e), robust(env, b, e), metric, margin=margin, label=label)
                 for e in errors)


def _lr_drop_vs(a: CellKey, b: CellKey) -> Comparison:
    """The comparison: the normalised rate of ``a`` falls by more than that of ``b``, over the instances both have."""
    return Comparison("degradation", a, b, rate_drop, label="fall of the normalised rate (first → last fifth)")


CLAIMS: tuple[Claim, ...] = (
    Claim("pendulum-steeper",
          "Due to the coarser exploration in the initial learning phase the learning curve is steeper in comparison "
          "to COACH. [...] GPC and GPC-NS [...] outperform COACH mainly in the leading domain.",
          "V-A, Fig. 5", "convergence",
          tuple(Comparison("superiority", robust("pendulum", g, 0.0), robust("pendulum", "coach", 0.0), early_return,
                           label="training return, first third of the episodes") for g in ("gpc", "gpc-ns"))),
    Claim("pendulum-final-similar", "The final performance is similar.", "V-A, Fig. 5", "similarity",
          (Comparison("similarity", robust("pendulum", "gpc", 0.0), robust("pendulum", "coach", 0.0), final_return,
                      margin=TASKS["pendulum"].margin, label="final return"),)),
    Claim("pendulum-gpc-ns-same",
          "GPC and GPC-NS show nearly the same performance [...] The GPC variants show similar convergence and "
          "robustness properties.", "V-A, Fig. 5", "similarity",
          _every_error("pendulum", "gpc", "gpc-ns", final_return, "similarity", "final return",
                       margin=TASKS["pendulum"].margin)),
    Claim("lr-decays",
          "For GPC we see a more aggressive learning rate for the initial learning phase, which diminishes upon "
          "convergence. [...] the learning rates of the GPC implementations diminish over time",
          "V-A, Fig. 6", "degradation",
          tuple(Comparison("threshold", rate_cell(g, e), None, rate_drop, margin=0.0,
                           label="fall of the normalised rate (first → last fifth of the feedback instances)")
                for g in ("gpc", "gpc-ns") for e in (0.0, 0.2))),
    Claim("lr-contrast-coach", "In contrast to existing methods, the learning rates of the GPC implementations "
          "diminish over time", "V-A, Fig. 6", "degradation",
          tuple(_lr_drop_vs(rate_cell(g, 0.0), rate_cell("coach", 0.0)) for g in ("gpc", "gpc-ns"))),
    Claim("lr-gradual", "For 20% erroneous feedback this propagation is more gradual", "V-A, Fig. 6",
          "degradation", (Comparison("degradation", rate_cell("gpc", 0.0), rate_cell("gpc", 0.2), rate_drop,
                                     label="fall over the feedback instances both error rates reach"),)),
    Claim("cartpole-steeper", "The steeper initial learning curve [...] also distinguishes GPC from COACH in the "
          "Cart-Pole environment", "V-A, Fig. 7", "convergence",
          (Comparison("superiority", robust("cartpole", "gpc", 0.0), robust("cartpole", "coach", 0.0), early_return,
                      label="training return, first third of the episodes"),)),
    Claim("cartpole-coach-takeoff", "The protracted take-off time for COACH is presumably a result of the human "
          "feedback supervised learner module [...] that adopts a reduced learning rate for the initial learning "
          "phase.", "V-A, Fig. 7", "convergence",
          (Comparison("convergence", robust("cartpole", "gpc", 0.0), robust("cartpole", "coach", 0.0),
                      episodes_to_takeoff, label="episodes to take-off (a training return of half the solved 195)"),
           Comparison("threshold", robust("cartpole", "coach", 0.0), None, rate_rise, margin=0.0,
                      label="rise of COACH's normalised rate (first → last fifth of its feedback instances)")),
          note="read as: COACH takes off later than GPC, and its rate starts low and rises"),
    Claim("cartpole-every-error", "For every error rate GPC outperforms COACH.", "V-A, Fig. 7", "superiority",
          _every_error("cartpole", "gpc", "coach", training_return, label="mean training return")),
    Claim("cartpole-both-ideal", "Both GPC implementations outperform COACH for ideal feedback.", "V-A, Fig. 7",
          "superiority", _every_error("cartpole", "gpc", "coach", training_return, label="mean training return",
                                      errors=(0.0,))
          + _every_error("cartpole", "gpc-ns", "coach", training_return, label="mean training return",
                         errors=(0.0,))),
    Claim("cartpole-gpc-robust", "GPC shows good robustness to erroneous feedback [...] the lacking robustness of "
          "the COACH implementation", "V-A, Fig. 7; V-C", "degradation",
          (Comparison("degradation", robust("cartpole", "coach", 0.0), robust("cartpole", "gpc", 0.0),
                      training_return, a2=robust("cartpole", "coach", 0.2), b2=robust("cartpole", "gpc", 0.2),
                      label="loss of mean training return e = 0 → 0.2 (COACH's minus GPC's)"),)),
    Claim("cartpole-ns-brittle", "GPC shows good robustness to erroneous feedback, whereas GPC-NS is more brittle.",
          "V-A, Fig. 7", "degradation",
          (Comparison("degradation", robust("cartpole", "gpc-ns", 0.0), robust("cartpole", "gpc", 0.0),
                      training_return, a2=robust("cartpole", "gpc-ns", 0.2), b2=robust("cartpole", "gpc", 0.2),
                      label="loss of mean training return e = 0 → 0.2 (GPC-NS's minus GPC's)"),)),
    Claim("lunar-every-error", "Both GPC and GPC-NS outperform COACH for every error rate.", "V-A, Fig. 8",
          "superiority", _every_error("lunarlander", "gpc", "coach", final_return, label="final return")
          + _every_error("lunarlander", "gpc-ns", "coach", final_return, label="final return")),
    Claim("lunar-coach-fails", "COACH was unable to achieve any performance", "V-A, Fig. 8", "no-gain",
          tuple(Comparison("no-gain", robust("lunarlander", "coach", e), untaught("lunarlander"), final_return,
                           margin=TASKS["lunarlander"].margin,
                           label="gain of the final return over the untaught policy below "
                                 f"±{TASKS['lunarlander'].margin:g}")
                for e in (0.0, 0.1, 0.2)),
          note="read as: COACH's final policy does no better than the untaught one (within the task's margin)"),
    Claim("lunar-gpc-good", "Both GPC implementations achieve good performance either for ideal or erroneous "
          "feedback.", "V-A, Fig. 8", "threshold",
          tuple(Comparison("threshold", robust("lunarlander", g, e), None, final_return,
                           margin=TASKS["lunarlander"].solved, label="final return above the solved 200")
                for g in ("gpc", "gpc-ns") for e in (0.0, 0.1, 0.2))),
    Claim("ablation-i-best", "AL combined with ALR has superior performance.", "V-B, Fig. 9", "superiority",
          tuple(Comparison("superiority", case("i"), case(o), training_return, label="mean training return")
                for o in ("ii", "iii", "iv"))),
    Claim("ablation-components", "The individual components (ALR and AL resp.) both prove their significance "
          "compared to the baseline.", "V-B, Fig. 9", "superiority",
          tuple(Comparison("superiority", case(o), case("iv"), training_return, label="mean training return")
                for o in ("iii", "ii"))),
    Claim("alr-faster", "the Adaptive Learning Rate accelerates the convergence [...]", "V-B, Fig. 9",
          "convergence",
          (Comparison("convergence", case("i"), case("ii"), episodes_to_solved, label="episodes to 195"),
           Comparison("convergence", case("iii"), case("iv"), episodes_to_solved, label="episodes to 195"))),
    Claim("alr-less-feedback", "[...] with less feedback.", "V-B, Fig. 9", "feedback",
          (Comparison("feedback", case("i"), case("ii"), corrections, label="corrections (AL decides how many)"),)),
    Claim("alr-mean-rate", "The average learning rate for the ALR tests measures 0.0386 for i and 0.0374 for iii, "
          "which is lower on average [...] to the static rate of r_c = 0.4", "V-B", "value",
          tuple(Comparison("value", case(c), None, mean_learning_rate, margin=PAPER_MEAN_ALR[c],
                           label=f"mean learning rate r = σ_p + σ_h + c_r (eq. (8)) ≈ the paper's {PAPER_MEAN_ALR[c]}")
                for c in ("i", "iii"))
          + tuple(Comparison("threshold", case(c), None, mean_learning_rate, margin=0.4, below=True,
                             label="mean learning rate below r_c = 0.4") for c in ("i", "iii"))),
    Claim("alr-mean-rate-variances", "The average learning rate for the ALR tests measures 0.0386 for i and 0.0374 "
          "for iii", "V-B", "value",
          tuple(Comparison("value", case(c), None, variance_rate, margin=PAPER_MEAN_ALR[c],
                           label=f"σ_p² + σ_h² + c_r ≈ the paper's {PAPER_MEAN_ALR[c]}") for c in ("i", "iii")),
          note="eq. (8) read with the variances σ² in place of σ: our reading of the paper's numbers, not its text"),
    Claim("al-drastic", "We have addressed the potential of AL and demonstrated how eliciting feedback for actions "
          "with greatest uncertainty yields drastic improvements on convergence.", "VI", "convergence",
          (Comparison("convergence", case("ii"), case("iv"), episodes_to_solved,
                      label="episodes to 195, AL (ii) vs the same feedback without it (iv)"),),
          note="AL alone (ii) against the baseline with as much feedback (iv), both at the constant rate"),
    Claim("conclusion-every-domain", "Our novel framework outperform COACH on every domain tested by means of faster "
          "learning and better robustness to erroneous feedback.", "VI", "superiority",
          tuple(Comparison("superiority", robust(env, "gpc", 0.0), robust(env, "coach", 0.0), early_return,
                           label="faster learning: training return, first third of the episodes") for env in TASKS)
          + tuple(Comparison("degradation", robust(env, "coach", 0.0), robust(env, "gpc", 0.0), training_return,
                             a2=robust(env, "coach", 0.2), b2=robust(env, "gpc", 0.2),
                             label="better robustness: loss of mean training return e = 0 → 0.2 (COACH's minus "
                                   "GPC's)") for env in TASKS)),
    Claim("human-validation", "For the Inverted Pendulum and the Cart-Pole environment both COACH and GPC converge "
          "to maximal performance. [...] the difference in return for the Lunar Lander environment",
          "V-C, Fig. 10", "similarity", cannot="needs human teachers; the oracle studies cannot stand in for them"),
)


# The teachers study's hypotheses (ours, not the paper's): what a teacher that errs like a person does to GPC,
# and what credit assignment gives back; (id, statement, kind, (learner, model) a, (learner, model) b), each
# judged on every task separately, exactly as the paper's claims are.
_HYPOTHESES = (
    ("delay-hurts", "A reaction delay of 0.3 s hurts GPC when each correction is applied to the state the agent "
     "is in when it arrives.", "superiority", ("gpc", "oracle"), ("gpc", "delay")),
    ("credit-repairs", "Credit assignment (the correction applied to the state the teacher reacted to, at the "
     "delay the learner estimates) repairs it: credit-assigned GPC beats naive GPC under that delay.",
     "superiority", ("gpc", "delay+credit"), ("gpc", "delay")),
    ("credit-recovers", "With credit assignment, a 0.3 s delay costs GPC little: its final return is similar to "
     "that under the undelayed oracle.", "similarity", ("gpc", "delay+credit"), ("gpc", "oracle")),
    ("credit-jitter", "Credit assignment also helps when the delay varies (0.4 ± 0.15 s).",
     "superiority", ("gpc", "jitter+credit"), ("gpc", "jitter")),
    ("credit-human", "Under the human-like teacher (every model at once), credit-assigned GPC beats naive GPC.",
     "superiority", ("gpc", "human+credit"), ("gpc", "human")),
    ("human-gpc-over-coach", "Under the human-like teacher, credit-assigned GPC beats COACH with its own credit "
     "assigner.", "superiority", ("gpc", "human+credit"), ("coach", "human+credit")),
    ("lapses-cheap", "Missing 30 % of the moments to correct costs GPC little (similar final return).",
     "similarity", ("gpc", "lapse"), ("gpc", "oracle")),
    ("bias-hurts", "A teacher whose reference is off by a tenth of the action's range teaches a worse policy.",
     "superiority", ("gpc", "oracle"), ("gpc", "bias")),
)

TEACHER_CLAIMS: tuple[Claim, ...] = tuple(
    Claim(f"{name}-{env}", statement, f"teachers, {env}", kind,
          (Comparison(kind, taught(env, *a), taught(env, *b), final_return, label="final return",
                      margin=TASKS[env].margin if kind == "similarity" else 0.0),))
    for name, statement, kind, a, b in _HYPOTHESES for env in TASKS
)


# ------------------------------------------------------------------------------------------ verdicts
@dataclass
class Verdict:
    """The outcome of one claim.

    Attributes:
        claim: the claim.
        status: "held", "not held" or "not evaluated".
        reason: why not evaluated, or "".
        tests: per comparison: test name, n per side, the means, difference, CI, effect size, p, passed.
    """

    claim: Claim
    status: str
    reason: str = ""
    tests: list[dict[str, Any]] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        """The verdict as plain data (``summary.json``)."""
        return {"id": self.claim.id, "quote": self.claim.quote, "section": self.claim.section,
                "kind": self.claim.kind, "note": self.claim.note, "status": self.status, "reason": self.reason,
                "cells": [list(c) for c in self.claim.cells()], "tests": self.tests}


def _bootstrap(values: list[np.ndarray], combine: Callable[..., float], seed: int = 0) -> tuple[float, float, float]:
    """A 95 % percentile interval of ``combine(*means)`` and the one-sided bootstrap p of it being ≤ 0."""
    rng = np.random.default_rng(seed)
    draws = np.empty(BOOTSTRAP)
    for i in range(BOOTSTRAP):
        draws[i] = combine(*[v[rng.integers(0, v.size, v.size)].mean() for v in values])
    low, high = np.percentile(draws, [2.5, 97.5])
    p = float((np.sum(draws <= 0) + 1) / (BOOTSTRAP + 1))
    return float(low), float(high), p


def _hedges_g(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = a.size, b.size
    pooled = math.sqrt(((na - 1) * a.var(ddof=1) + (nb - 1) * b.var(ddof=1)) / (na + nb - 2))
    diff = a.mean() - b.mean()
    if pooled == 0:
        return 0.0 if diff == 0 else math.copysign(math.inf, diff)
    return float(diff / pooled * (1 - 3 / (4 * (na + nb) - 9)))


def _welch_greater(a: np.ndarray, b: np.ndarray, shift: float = 0.0) -> float:
    """One-sided Welch p of mean(a) − mean(b) > shift; equal constant samples (a tie) give p = 1."""
    diff = a.mean() - b.mean() - shift
    if _constant(a) and _constant(b):
        return 0.0 if diff > 0 else 1.0
    return float(stats.ttest_ind(a - shift, b, equal_var=False, alternative="greater").pvalue)


def _constant(x: np.ndarray) -> bool:
    """All values equal up to rounding (a t-test is undefined, and scipy warns, on such samples)."""
    return bool(np.allclose(x, x.mean(), rtol=1e-9, atol=1e-12))


def _fmt(x: float) -> float | None:
    return None if not np.isfinite(x) else round(float(x), 4)


def _one_sample(a: np.ndarray, value: float, alternative: str) -> float:
    """One-sided one-sample t p of mean(a) vs ``value``; a constant sample is decided by its mean alone."""
    if _constant(a):
        return 0.0 if (a.mean() < value if alternative == "less" else a.mean() > value) else 1.0
    return float(stats.ttest_1samp(a, value, alternative=alternative).pvalue)


def _value(c: Comparison, results: Results) -> dict[str, Any]:
    """TOST of the mean against the paper's number, within ±``VALUE_TOLERANCE`` of it."""
    a = c.metric(results[c.a])
    a = a[np.isfinite(a)]
    if a.size < 2:
        return {"test": "none", "n": [int(a.size)], "p": None, "passed": False, "difference": None,
                "note": "too few finite values"}
    tol = VALUE_TOLERANCE * abs(c.margin)
    p = max(_one_sample(a, c.margin - tol, "greater"), _one_sample(a, c.margin + tol, "less"))
    low, high, _ = _bootstrap([a], lambda m: m)
    return {"test": f"TOST (one-sample t), within ±{VALUE_TOLERANCE:.0%} of the value", "n": [int(a.size)],
            "mean_a": _fmt(a.mean()), "sd_a": _fmt(a.std(ddof=1)), "value": c.margin, "tolerance": _fmt(tol),
            "difference": _fmt(a.mean() - c.margin), "ratio": _fmt(a.mean() / c.margin) if c.margin else None,
            "ci95": [_fmt(low), _fmt(high)], "effect_size": None, "p": _fmt(p), "passed": bool(p < ALPHA)}


def _no_gain(c: Comparison, results: Results) -> dict[str, Any]:
    """The gain of a over the baseline b, paired by seed, is below the margin (one-sided one-sample t)."""
    assert c.b is not None
    base = {r["run"].get("seed", i): v for i, (r, v) in enumerate(zip(results[c.b], c.metric(results[c.b]),
                                                                       strict=True))}
    pairs = [(v, base[r["run"].get("seed", i)]) for i, (r, v) in enumerate(zip(results[c.a],
                                                                             c.metric(results[c.a]), strict=True))
             if r["run"].get("seed", i) in base]
    gain = np.array([x - y for x, y in pairs], dtype=np.float64)
    gain = gain[np.isfinite(gain)]
    if gain.size < 2:
        return {"test": "none", "n": [int(gain.size)], "p": None, "passed": False, "difference": None,
                "note": "too few seeds in both cells"}
    p = _one_sample(gain, c.margin, "less")
    low, high, _ = _bootstrap([gain], lambda m: m)
    a, b = np.array([x for x, _ in pairs]), np.array([y for _, y in pairs])
    return {"test": "paired one-sample t, one-sided: gain below the margin", "n": [int(gain.size)],
            "mean_a": _fmt(a.mean()), "sd_a": _fmt(a.std(ddof=1)), "mean_b": _fmt(b.mean()),
            "sd_b": _fmt(b.std(ddof=1)),
            "value": c.margin, "difference": _fmt(gain.mean()), "ci95": [_fmt(low), _fmt(high)],
            "effect_size": None, "p": _fmt(p), "passed": bool(p < ALPHA)}


def _compare(c: Comparison, results: Results) -> dict[str, Any]:
    sign = -1.0 if c.kind == "convergence" else 1.0  # fewer episodes to solved is better
    if c.kind == "feedback":
        sign = -1.0  # fewer corrections
    if c.kind == "value":
        return _value(c, results)
    if c.kind == "no-gain":
        return _no_gain(c, results)
    if c.kind == "threshold":
        a = c.metric(results[c.a])
        a = a[np.isfinite(a)]
        diff = (c.margin - a.mean()) if c.below else (a.mean() - c.margin)
        if _constant(a):
            p = 0.0 if diff > 0 else 1.0
        else:
            p = float(stats.ttest_1samp(a, c.margin, alternative="less" if c.below else "greater").pvalue)
        low, high, _ = _bootstrap([a], lambda m: m)
        sd = a.std(ddof=1)
        return {"test": "one-sample t", "n": [int(a.size)], "mean_a": _fmt(a.mean()), "sd_a": _fmt(sd),
                "value": c.margin, "difference": _fmt(diff), "ci95": [_fmt(low), _fmt(high)],
                "effect_size": _fmt(diff / sd) if sd > 0 else None, "p": _fmt(p),
                "passed": bool(p < ALPHA and diff > 0)}
    if c.kind == "degradation" and c.a2 is not None and c.b2 is not None:
        groups = [c.metric(results[k]) for k in (c.a, c.a2, c.b, c.b2)]

        def combine(a0: float, a2: float, b0: float, b2: float) -> float:
            return (a0 - a2) - (b0 - b2)

        diff = combine(*[g.mean() for g in groups])
        low, high, p = _bootstrap(groups, combine)
        p = p if diff > 0 else 1.0
        return {"test": "bootstrap, difference of the losses", "n": [int(g.size) for g in groups],
                "loss_a": _fmt(groups[0].mean() - groups[1].mean()),
                "loss_b": _fmt(groups[2].mean() - groups[3].mean()),
                "difference": _fmt(diff), "ci95": [_fmt(low), _fmt(high)], "effect_size": None, "p": _fmt(p),
                "passed": bool(p < ALPHA and diff > 0)}
    assert c.b is not None
    if c.kind == "degradation":  # a rate that falls more in a than in b, over the instances both have
        window = _common_window(results[c.a], results[c.b])
        a, b = rate_drop(results[c.a], window), rate_drop(results[c.b], window)
    else:
        a, b = sign * c.metric(results[c.a]), sign * c.metric(results[c.b])
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size < 2 or b.size < 2:
        return {"test": "none", "n": [int(a.size), int(b.size)], "p": None, "passed": False,
                "difference": None, "note": "too few finite values"}
    diff = float(a.mean() - b.mean())
    low, high, _ = _bootstrap([a, b], lambda x, y: x - y)
    out: dict[str, Any] = {"n": [int(a.size), int(b.size)], "mean_a": _fmt(sign * a.mean()),
                           "sd_a": _fmt(a.std(ddof=1)), "mean_b": _fmt(sign * b.mean()), "sd_b": _fmt(b.std(ddof=1)),
                           "difference": _fmt(sign * diff), "ci95": sorted([_fmt(sign * low), _fmt(sign * high)]),
                           "effect_size": _fmt(sign * _hedges_g(a, b))}
    if c.kind == "similarity":
        p = max(_welch_greater(a, b, -c.margin), _welch_greater(b, a, -c.margin))
        out.update(test=f"TOST (Welch), margin ±{c.margin:g}", p=_fmt(p), passed=bool(p < ALPHA))
        return out
    p = _welch_greater(a, b)
    same = np.array_equal(np.sort(a), np.sort(b))
    u = 1.0 if same else float(stats.mannwhitneyu(a, b, alternative="greater").pvalue)
    out.update(test="Welch's t, one-sided", p=_fmt(p), p_mann_whitney=_fmt(u), passed=bool(p < ALPHA and diff > 0))
    return out


def judge(claim: Claim, results: Results) -> Verdict:
    """The verdict on one claim from the cells' per-seed results (cells missing from ``results`` are not run)."""
    if claim.cannot:
        return Verdict(claim, "not evaluated", claim.cannot)
    missing = [c for c in claim.cells() if not results.get(c)]
    if missing:
        return Verdict(claim, "not evaluated", "not in this run: " + "; ".join(_name(c) for c in missing))
    few = [(c, len(results[c])) for c in claim.cells() if len(results[c]) < MIN_SEEDS]
    if few:
        return Verdict(claim, "not evaluated", f"needs at least {MIN_SEEDS} seeds per cell: "
                       + "; ".join(f"{_name(c)} has {n}" for c, n in few))
    tests = []
    for comparison in claim.comparisons:
        test = _compare(comparison, results)
        test["comparison"] = _describe(comparison)
        tests.append(test)
    return Verdict(claim, "held" if all(t["passed"] for t in tests) else "not held", "", tests)


def judge_all(results: Results, claims: Sequence[Claim] = CLAIMS) -> list[Verdict]:
    """Verdicts on every claim, in the table's order."""
    return [judge(claim, results) for claim in claims]


def _name(cell: CellKey) -> str:
    study, env, learner, label, error, rate = cell
    if study == "teachers":
        return f"{env} {learner} ({label})"
    if label == "untaught":
        return f"{env} untaught policy"
    name = f"{env} {learner}" + (f" ({label})" if label else "") + f" e={error:g}"
    return name + (f" γ={rate:g}" if study == "robustness" else "") + ("" if study == "robustness" else f" [{study}]")


def _describe(c: Comparison) -> str:
    if c.kind in ("threshold", "value"):
        return f"{_name(c.a)}: {c.label}"
    if c.kind == "no-gain":
        assert c.b is not None
        return f"{c.label}: {_name(c.a)} vs {_name(c.b)}"
    if c.a2 is not None and c.b2 is not None:
        return f"{c.label}: {_name(c.a)}→e={c.a2[4]:g} vs {_name(c.b)}→e={c.b2[4]:g}"
    assert c.b is not None
    if c.kind in ("convergence", "feedback"):
        return f"{c.label}: {_name(c.a)} < {_name(c.b)} (fewer is better)"
    rel = "≈" if c.kind == "similarity" else ">"
    return f"{c.label}: {_name(c.a)} {rel} {_name(c.b)}"
