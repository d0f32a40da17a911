"""A study's protocol: its TOML file, read into a ``Protocol`` whose keys are declared once, with constraints.

``docs/study-example.toml`` documents every key: ``[study]`` (each a field of ``Protocol``, with the
constraint a value must meet), ``[pacing]`` (steps per second per environment) and one ``[[condition]]``
per environment × learner. A bad file is refused in one line that names the table, the key and what it takes.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gpc.app.options import OrNone, Text, read_table
from gpc.settings import Boolean, Constraint, Integer, Options, Real, SettingError, Settings, parse_setting, setting

__all__ = ["DEFAULT_INSTRUCTIONS", "PARTICIPANTS_FILE", "PARTICIPANT_ID", "PREFERENCE", "TLX_SCALES", "Condition",
           "Participant", "ParticipantIDs", "Protocol", "credit_off", "load_participants", "load_protocol",
           "parse_protocol"]

# NASA-TLX raw scales (Hart & Staveland 1988; "raw TLX": the unweighted mean of the six), 0–100.
TLX_SCALES = (
    ("mental", "Mental demand: how mentally demanding was the task?", "very low", "very high"),
    ("physical", "Physical demand: how physically demanding was the task?", "very low", "very high"),
    ("temporal", "Temporal demand: how hurried or rushed was the pace of the task?", "very low", "very high"),
    ("performance", "Performance: how successful were you in accomplishing what you were asked to do?",
     "perfect", "failure"),
    ("effort", "Effort: how hard did you have to work to accomplish your level of performance?", "very low",
     "very high"),
    ("frustration", "Frustration: how insecure, discouraged, irritated, stressed and annoyed were you?",
     "very low", "very high"),
)
PREFERENCE = ("preference", "How much did you like teaching with {label}?", "not at all", "very much")

DEFAULT_INSTRUCTIONS = """\
You will teach a controller by correcting it. Watch the agent; when an action should be larger, press the
key for "more", when it should be smaller, the key for "less". Each press is one correction. Your goal is
to make it learn its task as fast as possible: to have it doing the task well in as few episodes as you can.
You will teach with different methods, shown only as "method A", "method B", ...: we do not tell you how
they differ. Each method starts with practice runs to get acquainted; the runs after them are recorded.
Space pauses and resumes, Backspace ends the episode, Escape ends the session (you can continue later)."""
# The goal is the paper's (Sec. IV-B): its participants taught "with the objective to achieve convergence as fast
# as possible".

PARTICIPANT_ID = re.compile(r"\A[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\Z")  # \Z: "$" would let a final newline through
"""What a participant ID may be: letters, digits, '_', '-' or '.', starting with a letter or digit."""


@dataclass(frozen=True)
class ParticipantIDs(Constraint):
    """A list of participant IDs (``PARTICIPANT_ID``), each once; stored as a tuple."""

    def convert(self, name: str, value: Any) -> tuple[str, ...]:
        """The IDs as a tuple."""
        if not isinstance(value, list | tuple) or not all(isinstance(p, str) and PARTICIPANT_ID.match(p)
                                                          for p in value) or len(set(value)) != len(value):
            raise self._fail(name, value)
        return tuple(value)

    def text(self) -> str:
        """What the list holds."""
        return "a list of IDs (letters, digits, '_', '-', '.'), each once"


@dataclass(frozen=True)
class Condition:
    """One environment × learner of a study.

    Attributes:
        env: the environment (``gpc envs``).
        learner: the learner's registry name (hidden from the participant).
        preset: "tuned" or "paper".
        settings: learner settings on top of the preset (``gpc teach --set``).
    """

    env: str
    learner: str
    preset: str = "tuned"
    settings: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Protocol(Settings):
    """A human-teacher study, as its TOML file says (docs/study-example.toml documents every key).

    Every field with a constraint is a key of ``[study]``; ``conditions`` and ``pacing`` come from the
    ``[[condition]]`` and ``[pacing]`` tables.

    Attributes:
        name: the study's name.
        conditions: environment × learner, in the order the environments are met.
        seed: seeds the blind labels and every run's episodes.
        practice_runs: practice runs per condition, before its recorded ones (the paper: 2).
        recorded_runs: recorded runs per condition (the paper: 2).
        episodes: episodes per run.
        pacing: steps per second per environment when a person teaches (elsewhere ``gpc.envs.person_pace``).
        max_steps: an optional cap on each episode's length.
        active_learning: the learner asks for feedback: the terminal shows a cue when its query probability
            is at least ``cue_threshold``, and a simulated participant corrects with that probability.
        cue_threshold: see ``active_learning``.
        start: how every episode after a run's first begins for a person, "paused" (press Space) or
            "countdown"; a run's first episode always waits for Space.
        countdown: the countdown's length in seconds.
        questionnaire: ask the NASA-TLX raw scales and a 1–7 preference after every recorded run.
        instructions: shown before the first run.
        participants: optional: the participant IDs in the order they take part (their Latin-square rows).
        feedback_rate: the simulated participant's γ (piloting with the oracle).
        error_rate: the simulated participant's error rate e.
        credit: credit assignment for a person's corrections (applied to the state they reacted to, a reaction
            delay earlier; GPC's and COACH's own, as ``gpc teach --credit on``). Off by default: the paper's
            study had none (Sec. II-A: "this study will not exploit this feature"). Off, every condition
            gets ``credit_delay = 0`` (and COACH ``credit_assignment = 0``) unless its settings say otherwise.
    """

    name: str = setting("", Text(), "the study's name")
    conditions: tuple[Condition, ...] = ()
    seed: int = setting(0, Integer(0), "seeds the blind labels and every run's episodes")
    practice_runs: int = setting(2, Integer(0), "practice runs per condition")
    recorded_runs: int = setting(2, Integer(1), "recorded runs per condition")
    episodes: int = setting(10, Integer(1), "episodes per run")
    pacing: Mapping[str, float] = field(default_factory=dict)
    max_steps: int | None = setting(None, OrNone(Integer(1)), "a cap on each episode's length")
    active_learning: bool = setting(False, Boolean(), "the learner asks for feedback")
    cue_threshold: float = setting(0.5, Real(0.01, 1.0), "the query probability that shows the cue")
    start: str = setting("paused", Options(("paused", "countdown")), "how later episodes begin for a person")
    countdown: float = setting(3.0, Real(0.0, 30.0), "the countdown's length in seconds")
    questionnaire: bool = setting(True, Boolean(), "ask the NASA-TLX and a preference after recorded runs")
    instructions: str = setting(DEFAULT_INSTRUCTIONS, Text(strip=True), "shown before the first run")
    participants: tuple[str, ...] = setting((), ParticipantIDs(), "the participant IDs in their order")
    feedback_rate: float = setting(0.05, Real(0.0, 1.0), "the simulated participant's γ")
    error_rate: float = setting(0.0, Real(0.0, 1.0), "the simulated participant's e")
    credit: bool = setting(False, Boolean(), "credit assignment for a person's corrections (the paper's: off)")

    @property
    def envs(self) -> list[str]:
        """The environments in the order they are met."""
        return list(dict.fromkeys(c.env for c in self.conditions))

    def learners(self, env: str) -> list[str]:
        """The learners of ``env`` in the protocol's order."""
        return [c.learner for c in self.conditions if c.env == env]

    def condition(self, env: str, learner: str) -> Condition:
        """The condition of ``env`` × ``learner``."""
        return next(c for c in self.conditions if c.env == env and c.learner == learner)

    def pace(self, env: str, frame_rate: float | None = None) -> float:
        """Steps per second for a person on ``env``: ``[pacing]``, else the task's (``gpc.envs.person_pace``)."""
        from gpc.envs import person_pace

        return float(self.pacing[env]) if env in self.pacing else person_pace(env, frame_rate)


_PACE = Real(0.0, 200.0, low_open=True)


def parse_protocol(data: Mapping[str, Any]) -> Protocol:
    """A ``Protocol`` from a TOML document's tables; a ``ValueError`` in one line names what is wrong."""
    unknown = set(data) - {"study", "pacing", "condition"}
    if unknown:
        raise ValueError(f"unknown table(s) {', '.join(sorted(unknown))}: expected [study], [pacing] and "
                         "[[condition]]")
    study = data.get("study")
    if not isinstance(study, Mapping) or "name" not in study:
        raise ValueError("a protocol needs a [study] table with at least name = \"...\"")
    values = read_table(Protocol, {**study, "name": str(study["name"])}, "[study]")
    pacing = data.get("pacing", {})
    if not isinstance(pacing, Mapping):
        raise ValueError("[pacing] must be a table of env = steps per second")
    for env, fps in pacing.items():
        try:
            _PACE.convert(env, fps)
        except SettingError:
            raise ValueError(f"[pacing] {env} must be a number of steps per second in (0, 200], got {fps!r}") \
                from None
    conditions = _conditions(data.get("condition", []))
    if not values.get("credit", False):
        # The session gives a person's learner credit assignment unless its settings say otherwise; they come last.
        conditions = tuple(Condition(c.env, c.learner, c.preset, {**credit_off(c.learner), **c.settings})
                           for c in conditions)
    protocol = Protocol(conditions=conditions, pacing=_pacing(pacing, conditions), **values)
    if protocol.active_learning and any(c.learner == "coach" for c in conditions):
        raise ValueError("[study] active_learning asks with the human model's uncertainty, which COACH does not "
                         "have: drop the coach conditions or active learning")
    return protocol


def _pacing(pacing: Mapping[str, Any], conditions: tuple[Condition, ...]) -> dict[str, float]:
    """``[pacing]`` by the conditions' env names; a key that is not one of their envs is refused (a typo)."""
    from gpc.envs import UnknownEnvironment, UnsupportedEnvironment, resolve

    envs = list(dict.fromkeys(c.env for c in conditions))
    out = {}
    for key, fps in pacing.items():
        try:
            env = resolve(str(key)).name
        except (UnknownEnvironment, UnsupportedEnvironment):
            env = None
        if env not in envs:
            raise ValueError(f"[pacing] {key} is not an environment of the protocol's conditions (they have "
                             f"{', '.join(envs)})")
        out[env] = float(fps)
    return out


def credit_off(learner: str) -> dict[str, int | bool]:
    """The settings that turn a learner's credit assignment off (empty for a learner without one).

    No delay, no window, and no estimate of its own (``credit_auto``, a person's default).
    """
    import dataclasses

    from gpc.registry import LEARNERS

    names = {f.name for f in dataclasses.fields(LEARNERS[learner].config_type)}
    off: dict[str, int | bool] = {"credit_delay": 0, "credit_assignment": 0, "credit_auto": False}
    return {name: value for name, value in off.items() if name in names}


def _conditions(raw_conditions: Any) -> tuple[Condition, ...]:
    """The ``[[condition]]`` tables, each env × learner once."""
    if not isinstance(raw_conditions, list) or not raw_conditions:
        raise ValueError("a protocol needs at least one [[condition]] with env and learner")
    conditions: list[Condition] = []
    for n, raw in enumerate(raw_conditions, 1):
        condition = _condition(raw, f"[[condition]] {n}")
        if any((c.env, c.learner) == (condition.env, condition.learner) for c in conditions):
            raise ValueError(f"[[condition]] {n}: {condition.env} × {condition.learner} is already a condition")
        conditions.append(condition)
    return tuple(conditions)


def _condition(raw: Any, where: str) -> Condition:
    """One ``[[condition]]``: a known env and learner, a preset, and settings the learner's config takes."""
    from gpc.envs import UnknownEnvironment, UnsupportedEnvironment, resolve
    from gpc.registry import LEARNERS

    if not isinstance(raw, Mapping) or "env" not in raw or "learner" not in raw:
        raise ValueError(f"{where}: needs env = \"...\" and learner = \"...\"")
    bad = set(raw) - {"env", "learner", "preset", "settings"}
    if bad:
        raise ValueError(f"{where}: unknown key(s) {', '.join(sorted(bad))} (known: env, learner, preset, settings)")
    try:
        env = resolve(str(raw["env"])).name
    except (UnknownEnvironment, UnsupportedEnvironment) as exc:
        raise ValueError(f"{where}: {exc}") from None
    learner = raw["learner"]
    if learner not in LEARNERS:
        raise ValueError(f"{where}: unknown learner {learner!r} (known: {', '.join(LEARNERS)})")
    preset = raw.get("preset", "tuned")
    if preset not in ("tuned", "paper"):
        raise ValueError(f"{where}: preset must be \"tuned\" or \"paper\", got {preset!r}")
    settings = raw.get("settings", {})
    if not isinstance(settings, Mapping):
        raise ValueError(f"{where}: settings must be a table of setting = value")
    try:
        parsed = {key: parse_setting(LEARNERS[learner].config_type, key, value if isinstance(value, str)
                                     else str(value)) for key, value in settings.items()}
    except (SettingError, ValueError, TypeError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    return Condition(env, learner, preset, parsed)


def load_protocol(path: str | Path) -> Protocol:
    """Read a protocol file; a ``ValueError`` in one line, starting with the path."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such protocol file")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text (byte {exc.start}); save the protocol as UTF-8") from None
    try:
        return parse_protocol(data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


PARTICIPANTS_FILE = "participants.toml"
"""Where a study's optional facts about its participants are kept: ``OUT/participants.toml``, beside their runs."""


@dataclass(frozen=True)
class Participant(Settings):
    """What a study may record about a participant, each optional; reported in aggregate only.

    The paper describes its teachers so ("in the age of 20 to 30, of different background", Sec. IV-B).

    Attributes:
        age: in years.
        background: e.g. a field of study or work, in a few words.
    """

    age: int | None = setting(None, OrNone(Integer(1, 120)), "in years")
    background: str | None = setting(None, OrNone(Text(strip=True)), "a field of study or work, in a few words")


def load_participants(out: str | Path) -> dict[str, Participant]:
    """``OUT/participants.toml``: a table per participant ID with an optional ``age`` and ``background``.

    Returns:
        participant ID → their facts (empty without the file). A ``ValueError`` in one line names what is wrong.
    """
    path = Path(out) / PARTICIPANTS_FILE
    if not path.is_file():
        return {}
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    out_: dict[str, Participant] = {}
    for participant, table in data.items():
        if not PARTICIPANT_ID.match(participant) or not isinstance(table, Mapping):
            raise ValueError(f"{path}: expected a table [ID] per participant (e.g. [P1] with age = 24 and "
                             f"background = \"...\"), got {participant!r}")
        try:
            out_[participant] = Participant(**read_table(Participant, dict(table), f"[{participant}]"))
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    return out_
