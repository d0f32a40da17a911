"""``gpc teach`` options for human-like teachers and credit assignment.

``--teacher-model SPEC`` puts teacher models (``teachers.models``) on top of the oracle, e.g.
``--teacher-model delay=0.3,jitter=0.1,lapse=0.1``; ``--credit on|off`` and ``--credit-delay SECONDS`` set the
learner's credit assignment (``credit_delay`` in steps, at the session's pacing). See docs/teachers.md.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from teachers.spec import HUMAN, MODEL_KEYS, mean_delay, parse_teacher_model

__all__ = [
    "PERSON_CREDIT_DELAY",
    "add_teacher_options",
    "credit_overrides",
    "pacing",
    "wrap_teacher",
]

# The reaction delay credit assignment assumes for a person (keyboard, mixed) when --credit-delay is not given.
PERSON_CREDIT_DELAY = 0.3


def _model_spec(text: str) -> list[Any]:
    try:
        return parse_teacher_model(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--teacher-model: ")) from None


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds ≥ 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a number of seconds ≥ 0, got {text}")
    return value


def add_teacher_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--teacher-model``, ``--credit`` and ``--credit-delay`` to ``gpc teach``."""
    parser.add_argument("--teacher-model", dest="teacher_model", type=_model_spec, default=None, metavar="SPEC",
                        help="human-like errors on top of the oracle: KEY=VALUE,... with keys "
                             f"{', '.join(MODEL_KEYS)} (e.g. delay=0.3,jitter=0.1,lapse=0.1), or 'human' for "
                             f"{HUMAN} (see docs/teachers.md)")
    parser.add_argument("--credit", default=None, choices=("on", "off"),
                        help="credit assignment: apply a correction to the state the teacher reacted to, "
                             "--credit-delay earlier (default: on for --teacher keyboard or mixed, off for the "
                             "oracle, as in the paper's studies)")
    parser.add_argument("--credit-delay", dest="credit_delay", type=_seconds, default=None, metavar="SECONDS",
                        help="the reaction delay credit assignment assumes (default: the --teacher-model delay, "
                             f"else {PERSON_CREDIT_DELAY:g} s); implies --credit on unless --credit off")


def pacing(args: argparse.Namespace, env: Any) -> float:
    """The session's steps per second: ``--fps``, else the env's frame rate (30 where it has none)."""
    fps = getattr(args, "fps", None)
    return float(fps) if fps else float(env.metadata.get("render_fps") or 30)


def _models(args: argparse.Namespace) -> list[Any]:
    return list(getattr(args, "teacher_model", None) or [])


def credit_on(args: argparse.Namespace) -> bool:
    """Whether credit assignment is on: ``--credit``, else on with ``--credit-delay`` or a person teaching."""
    credit = getattr(args, "credit", None)
    if credit is not None:
        return credit == "on"
    if getattr(args, "credit_delay", None) is not None:
        return True
    return getattr(args, "teacher", "oracle") in ("keyboard", "mixed", "terminal")


def credit_overrides(args: argparse.Namespace, env: Any, config_type: type) -> dict[str, Any]:
    """The learner settings that ``--credit`` and ``--credit-delay`` ask for (empty when credit is off).

    GPC takes ``credit_delay`` in steps; COACH takes the same delay and credits a window of one step there
    (its own credit assigner, Celemin & Ruiz-del-Solar 2019). A learner without such settings is refused.
    """
    import dataclasses


    if not credit_on(args):
        return {}
    seconds = getattr(args, "credit_delay", None)
    if seconds is None:
        seconds = mean_delay(_models(args))
    if seconds is None:
        seconds = PERSON_CREDIT_DELAY
    steps = int(round(seconds * pacing(args, env)))
    names = {f.name for f in dataclasses.fields(config_type)}
    if "credit_delay" not in names:
        raise ValueError(f"--credit: the {config_type.__name__} learner has no credit assignment")
    overrides: dict[str, Any] = {"credit_delay": steps}
    if "credit_assignment" in names:  # COACH: a window of one step at the delay
        overrides["credit_assignment"] = 1
    return overrides


def wrap_teacher(teacher: Any, args: argparse.Namespace, env: Any, seed: int | None = 0) -> Any:
    """The oracle ``teacher`` with the ``--teacher-model`` models on top (itself when there are none)."""
    from teachers.models import ModelledTeacher

    models = _models(args)
    if not models:
        return teacher
    return ModelledTeacher(teacher, models, fps=pacing(args, env), seed=seed)
