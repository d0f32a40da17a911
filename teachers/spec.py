"""The ``--teacher-model`` vocabulary: teacher models (``teachers.models``) from ``KEY=VALUE,...`` or ``human``.

``delay=0.3,jitter=0.1,lapse=0.1`` is a ``Delay(0.3, 0.1)`` and a ``Lapse(0.1)``; ``human`` is a documented
combination of them all. Each key is declared once in ``MODEL_KEYS`` (its meaning, the key it needs, the values
it takes); the range of each value is the model's own (its constructor checks it), so a bad value is refused
with the model's words.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from teachers.models import (
    Anticipate,
    Bias,
    Delay,
    Fatigue,
    Hold,
    Lapse,
    OneDimension,
    Repeat,
    TeacherModel,
    Threshold,
)

__all__ = ["HUMAN", "MODEL_KEYS", "ModelKey", "mean_delay", "parse_teacher_model"]


@dataclass(frozen=True)
class ModelKey:
    """One key of ``--teacher-model``.

    Attributes:
        doc: what it means, and the value it takes.
        needs: another key it makes sense only with ("" for none).
        choices: the only values it takes (empty: any finite number, which the model then checks).
    """

    doc: str
    needs: str = ""
    choices: tuple[float, ...] = ()


MODEL_KEYS: dict[str, ModelKey] = {
    "delay": ModelKey("mean reaction delay in seconds"),
    "jitter": ModelKey("the delay's standard deviation in seconds (needs delay)", needs="delay"),
    "lapse": ModelKey("probability of missing a moment to correct"),
    "fatigue": ModelKey("corrections after which the feedback rate has halved"),
    "threshold": ModelKey("perception noise: sd of the perceived error as a fraction of the action's range"),
    "bias": ModelKey("the reference shifted by this fraction of the action's range (negative: the other way)"),
    "onedim": ModelKey("1: correct one action dimension at a time (the most wrong one)", choices=(0.0, 1.0)),
    "repeat": ModelKey("press again where the error exceeds this fraction of the action's range"),
    "presses": ModelKey("how many presses in all when the error is large (default 2; needs repeat)", needs="repeat"),
    "anticipate": ModelKey("judge where the state will be this many seconds ahead (the last step's motion "
                           "carried on)"),
    "hold": ModelKey("hold a key down while the error lasts, correcting this many times a second (the keyboard's "
                     "repeat: 10)"),
}

# The model each key makes, in the order the models act (teachers.models: perceive, decide, repeat, delay).
_BUILD: tuple[tuple[str, Callable[[Mapping[str, float]], TeacherModel | None]], ...] = (
    ("delay", lambda v: Delay(v["delay"], v.get("jitter", 0.0))),
    ("lapse", lambda v: Lapse(v["lapse"])),
    ("fatigue", lambda v: Fatigue(v["fatigue"])),
    ("threshold", lambda v: Threshold(v["threshold"])),
    ("bias", lambda v: Bias(v["bias"])),
    ("onedim", lambda v: OneDimension() if v["onedim"] else None),
    ("repeat", lambda v: Repeat(v["repeat"], v.get("presses", 2))),
    ("anticipate", lambda v: Anticipate(v["anticipate"])),
    ("hold", lambda v: Hold(v["hold"])),
)

_WHY_NEEDED = {"jitter": "jitter is the spread of a delay; give delay=SECONDS too",
               "presses": "presses needs repeat=SIZE (the error beyond which a person presses again)"}

# A documented human-like combination: TAMER's 0.2–0.6 s window centred, and modest everything else.
HUMAN = "delay=0.4,jitter=0.15,lapse=0.1,fatigue=300,threshold=0.05,onedim=1,repeat=0.3,presses=2"


def parse_teacher_model(text: str) -> list[TeacherModel]:
    """The models of ``--teacher-model`` (``KEY=VALUE,...`` or ``human``), or a ``ValueError`` in one line."""
    text = text.strip()
    if not text:  # an empty --teacher-model (a shell variable left unset) is a mistake, not "no model"
        raise ValueError("--teacher-model: expected KEY=VALUE,... or human, got an empty value (leave the flag out "
                         "for the plain oracle)")
    if text == "human":
        text = HUMAN
    values = _values(text)
    for key in values:
        needed = MODEL_KEYS[key].needs
        if needed and needed not in values:
            raise ValueError(f"--teacher-model: {_WHY_NEEDED[key]}")
    try:
        models = [model for key, build in _BUILD if key in values and (model := build(values)) is not None]
    except ValueError as exc:
        raise ValueError(f"--teacher-model: {exc}") from None
    if not models and text:
        raise ValueError("--teacher-model: no model given")
    return models


def _values(text: str) -> dict[str, float]:
    """``KEY=VALUE,...`` as numbers, each key once and known, each value one its key takes."""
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
        values[key] = _number(key, raw.strip())
    return values


def _number(key: str, raw: str) -> float:
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"--teacher-model: {key} must be a number, got {raw!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"--teacher-model: {key} must be finite, got {raw!r}")
    choices = MODEL_KEYS[key].choices
    if choices and value not in choices:
        raise ValueError(f"--teacher-model: {key} must be {' or '.join(f'{c:g}' for c in choices)}, got {value:g}")
    return value


def mean_delay(models: list[TeacherModel]) -> float | None:
    """The mean reaction delay in seconds of teacher models (their ``Delay``'s), None without one."""
    return next((m.mean for m in models if isinstance(m, Delay)), None)
