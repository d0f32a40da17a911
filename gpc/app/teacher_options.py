"""``gpc teach`` options for human-like teachers and credit assignment.

``--teacher-model SPEC`` puts teacher models (``teachers.models``) on top of the oracle, e.g.
``--teacher-model delay=0.3,jitter=0.1,lapse=0.1``; ``--credit on|off`` and ``--credit-delay SECONDS`` set the
learner's credit assignment (``credit_delay`` in steps, at the session's pacing). See docs/teachers.md.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

__all__ = [
    "HUMAN",
    "MODEL_KEYS",
    "PERSON_CREDIT_DELAY",
    "add_teacher_options",
    "credit_overrides",
    "mean_delay",
    "pacing",
    "parse_teacher_model",
    "wrap_teacher",
]

# Key → (meaning, the value it takes): the vocabulary of --teacher-model.
MODEL_KEYS: dict[str, str] = {
    "delay": "mean reaction delay in seconds",
    "jitter": "the delay's standard deviation in seconds (needs delay)",
    "lapse": "probability of missing a moment to correct",
    "fatigue": "corrections after which the feedback rate has halved",
    "threshold": "perception noise: sd of the perceived error as a fraction of the action's range",
    "bias": "the reference shifted by this fraction of the action's range (negative: the other way)",
    "onedim": "1: correct one action dimension at a time (the most wrong one)",
    "repeat": "press again where the error exceeds this fraction of the action's range",
    "presses": "how many presses in all when the error is large (default 2; needs repeat)",
}

# A documented human-like combination: TAMER's 0.2–0.6 s window centred, and modest everything else.
HUMAN = "delay=0.4,jitter=0.15,lapse=0.1,fatigue=300,threshold=0.05,onedim=1,repeat=0.3,presses=2"

# The reaction delay credit assignment assumes for a person (keyboard, mixed) when --credit-delay is not given.
PERSON_CREDIT_DELAY = 0.3


def parse_teacher_model(text: str) -> list[Any]:
    """The models of ``--teacher-model`` (``KEY=VALUE,...`` or ``human``), or a ``ValueError`` in one line."""
    from teachers.models import Bias, Delay, Fatigue, Lapse, OneDimension, Repeat, Threshold

    text = text.strip()
    if text == "human":
        text = HUMAN
    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"--teacher-model: expected KEY=VALUE, got {item!r} (keys: {', '.join(MODEL_KEYS)})")
        if key not in MODEL_KEYS:
            raise ValueError(f"--teacher-model: unknown key {key!r} (keys: {', '.join(MODEL_KEYS)}, or 'human')")
        if key in values:
            raise ValueError(f"--teacher-model: {key} given twice")
        try:
            value = float(raw)
        except ValueError:
            raise ValueError(f"--teacher-model: {key} must be a number, got {raw.strip()!r}") from None
        if not math.isfinite(value):
            raise ValueError(f"--teacher-model: {key} must be finite, got {raw.strip()!r}")
        values[key] = value
    if "jitter" in values and "delay" not in values:
        raise ValueError("--teacher-model: jitter is the spread of a delay; give delay=SECONDS too")
    if "presses" in values and "repeat" not in values:
        raise ValueError("--teacher-model: presses needs repeat=SIZE (the error beyond which a person presses again)")
    if "onedim" in values and values["onedim"] not in (0.0, 1.0):
        raise ValueError(f"--teacher-model: onedim must be 0 or 1, got {values['onedim']:g}")
    models: list[Any] = []
    try:
        if "delay" in values:
            models.append(Delay(values["delay"], values.get("jitter", 0.0)))
        if "lapse" in values:
            models.append(Lapse(values["lapse"]))
        if "fatigue" in values:
            models.append(Fatigue(values["fatigue"]))
        if "threshold" in values:
            models.append(Threshold(values["threshold"]))
        if "bias" in values:
            models.append(Bias(values["bias"]))
        if values.get("onedim"):
            models.append(OneDimension())
        if "repeat" in values:
            models.append(Repeat(values["repeat"], values.get("presses", 2)))
    except ValueError as exc:
        raise ValueError(f"--teacher-model: {exc}") from None
    if not models and text:
        raise ValueError("--teacher-model: no model given")
    return models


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


def mean_delay(models: list[Any]) -> float | None:
    """The mean reaction delay in seconds of teacher models (their ``Delay``'s), None without one."""
    from teachers.models import Delay

    return next((m.mean for m in models if isinstance(m, Delay)), None)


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
