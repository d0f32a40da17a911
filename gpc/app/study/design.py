"""The order a participant meets the runs, and the blinding: a balanced Latin square and neutral labels.

Environment by environment (the protocol's order); within one, the learners in the participant's row of a
balanced Latin square (Williams 1949); per learner, the practice runs and then the recorded ones (Sec. IV-B).
The learners are shown only as "method A", "method B", ... (single blind).
"""

from __future__ import annotations

import re
import string
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gpc.app.study.protocol import PARTICIPANT_ID, Protocol

__all__ = ["StudyRun", "balanced_latin_square", "blind_labels", "describe_plan", "participant_index", "plan"]


def balanced_latin_square(n: int, row: int) -> list[int]:
    """Row ``row`` of a balanced Latin square over ``n`` conditions (Williams 1949).

    Every condition takes every position equally often, and follows every other condition equally often, over
    ``n`` consecutive rows when ``n`` is even, ``2n`` when it is odd (odd rows then run backwards).
    """
    if n < 1:
        raise ValueError(f"a Latin square needs at least one condition, got {n}")
    order, low, high = [], 0, 0
    for i in range(n):
        if i < 2 or i % 2:
            value, low = low, low + 1
        else:
            value, high = n - high - 1, high + 1
        order.append((value + row) % n)
    if n % 2 and row % 2:
        order.reverse()
    return order


def participant_index(protocol: Protocol, participant: str) -> int:
    """The participant's row of the Latin square: their place in ``participants``, else the number in the ID.

    "P1", "P2", ... (or "7", "s03") take rows 0, 1, ...; an ID without a number is refused unless the protocol
    lists its participants: any other rule (a hash) could give two participants the same order and undo the
    counterbalancing.
    """
    if not PARTICIPANT_ID.match(participant):
        raise ValueError(f"participant ID {participant!r}: use letters, digits, '_', '-' or '.' (e.g. P01)")
    if protocol.participants:
        if participant not in protocol.participants:
            raise ValueError(f"participant {participant!r} is not in the protocol's participants "
                             f"({', '.join(protocol.participants)})")
        return protocol.participants.index(participant)
    digits = re.findall(r"\d+", participant)
    if digits:
        return max(int(digits[-1]) - 1, 0)
    raise ValueError(f"participant ID {participant!r} has no number, and the number picks the participant's order "
                     "of the learners (P1 → the first row of the Latin square, P2 → the second, ...): number the IDs "
                     "(e.g. P1, P2), or list them in the protocol (participants = [...]) to give the order")


def blind_labels(protocol: Protocol) -> dict[tuple[str, str], str]:
    """(env, learner) → "method A", "method B", ...: per environment, a shuffle seeded by the study's seed.

    The same label means the same learner for every participant (so preferences can be pooled); the order a
    participant meets them is the Latin square's, not the labels'.
    """
    labels = {}
    for e, env in enumerate(protocol.envs):
        learners = sorted(protocol.learners(env))
        rng = np.random.default_rng(np.random.SeedSequence([protocol.seed, 7, e]))
        for letter, learner in zip(string.ascii_uppercase, rng.permutation(learners), strict=False):
            labels[(env, str(learner))] = f"method {letter}"
    return labels


@dataclass(frozen=True)
class StudyRun:
    """One run of a participant's plan.

    Attributes:
        index: its place in the plan (0-based).
        env: the environment.
        learner: the hidden learner.
        label: what the participant sees ("method A").
        kind: "practice" or "recorded".
        repeat: 1, 2, ... within its kind and condition.
        seed: the run's seed (the same for every learner at this place, so runs pair across learners).
    """

    index: int
    env: str
    learner: str
    label: str
    kind: str
    repeat: int
    seed: int

    @property
    def run_id(self) -> str:
        """The run's directory name (neutral: it does not name the learner)."""
        return f"{self.index + 1:02d}-{self.env}-{self.label.replace(' ', '-')}-{self.kind}-{self.repeat}"

    def public(self) -> dict[str, Any]:
        """What may be shown to the participant."""
        return {"run": self.index + 1, "env": self.env, "method": self.label, "kind": self.kind,
                "repeat": self.repeat}


def plan(protocol: Protocol, participant: str) -> list[StudyRun]:
    """The runs in the order ``participant`` meets them.

    Environment by environment (the protocol's order); within one, the learners in the participant's row of a
    balanced Latin square; per learner, ``practice_runs`` practice runs and then ``recorded_runs`` recorded
    ones (Sec. IV-B: two "dummy" runs to get acquainted, then two recorded runs).
    """
    row = participant_index(protocol, participant)
    labels = blind_labels(protocol)
    runs: list[StudyRun] = []
    for e, env in enumerate(protocol.envs):
        learners = protocol.learners(env)
        for learner in (learners[i] for i in balanced_latin_square(len(learners), row)):
            for kind, repeats in (("practice", protocol.practice_runs), ("recorded", protocol.recorded_runs)):
                for repeat in range(1, repeats + 1):
                    # The same episodes for every learner at this place, so that a participant's runs pair.
                    seed = int(np.random.SeedSequence(
                        [protocol.seed, row, e, kind == "recorded", repeat]).generate_state(1)[0] % 2**31)
                    runs.append(StudyRun(len(runs), env, learner, labels[(env, learner)], kind, repeat, seed))
    return runs


def describe_plan(runs: Sequence[StudyRun], reveal: bool = False) -> str:
    """The plan as lines; the learner only with ``reveal`` (for the experimenter)."""
    lines = []
    for run in runs:
        hidden = f"  [{run.learner}]" if reveal else ""
        lines.append(f"{run.index + 1:3d}. {run.env:12s} {run.label:9s} {run.kind} {run.repeat}{hidden}")
    return "\n".join(lines)
