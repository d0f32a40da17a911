"""``gpc study plan|run|report``: the paper's human study (Sec. IV-C, V-D) as a protocol anyone can run.

In the paper, participants teach every learner on every environment four times, two practice ("dummy") runs
to get acquainted and then two recorded runs, single blind: they are not told which algorithm they teach.
Fig. 9 is the average return of the recorded runs. Here a TOML protocol (docs/study-example.toml) says what
the study is; ``plan`` prints the order a participant meets the runs (the learners counterbalanced with a
balanced Latin square within each environment, shown only as "method A", "method B"); ``run`` walks a person
(or, to pilot it, the oracle) through the runs and stores each under ``OUT/<participant>/``, resuming at the
first unfinished run; ``report`` pools the participants into ``summary.md``, ``runs.csv`` and ``curves.rrd``.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import re
import string
import sys
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gpc.app.common import EXIT_INTERRUPTED, CLIError, StopFlag, plural

__all__ = [
    "TLX_SCALES",
    "Condition",
    "Protocol",
    "StudyRun",
    "add_study",
    "balanced_latin_square",
    "blind_labels",
    "cmd_study",
    "load_protocol",
    "paired_test",
    "parse_protocol",
    "participant_index",
    "plan",
    "report",
]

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

_DEFAULT_INSTRUCTIONS = """\
You will teach a controller by correcting it. Watch the agent; when an action should be larger, press the
key for "more", when it should be smaller, the key for "less". Each press is one correction. You will teach
with different methods, shown only as "method A", "method B", ...: we do not tell you how they differ.
Each method starts with practice runs to get acquainted; the runs after them are recorded.
Space pauses and resumes, Backspace ends the episode, Escape ends the session (you can continue later)."""

_PARTICIPANT = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


# ------------------------------------------------------------------------------------------- the protocol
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
class Protocol:
    """A human-teacher study, as its TOML file says (docs/study-example.toml documents every key).

    Attributes:
        name: the study's name.
        seed: seeds the blind labels and every run's episodes.
        conditions: environment × learner, in the order the environments are met.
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
    """

    name: str
    conditions: tuple[Condition, ...]
    seed: int = 0
    practice_runs: int = 2
    recorded_runs: int = 2
    episodes: int = 10
    pacing: Mapping[str, float] = field(default_factory=dict)
    max_steps: int | None = None
    active_learning: bool = False
    cue_threshold: float = 0.5
    start: str = "paused"
    countdown: float = 3.0
    questionnaire: bool = True
    instructions: str = _DEFAULT_INSTRUCTIONS
    participants: tuple[str, ...] = ()
    feedback_rate: float = 0.05
    error_rate: float = 0.0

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


_STUDY_KEYS = {"name", "seed", "practice_runs", "recorded_runs", "episodes", "max_steps", "active_learning",
               "cue_threshold", "start", "countdown", "questionnaire", "instructions", "participants",
               "feedback_rate", "error_rate"}


def parse_protocol(data: Mapping[str, Any]) -> Protocol:
    """A ``Protocol`` from a TOML document's tables; a ``ValueError`` in one line names what is wrong."""
    from gpc.envs import UnknownEnvironment, UnsupportedEnvironment, resolve
    from gpc.registry import LEARNERS
    from gpc.settings import SettingError, parse_setting

    unknown = set(data) - {"study", "pacing", "condition"}
    if unknown:
        raise ValueError(f"unknown table(s) {', '.join(sorted(unknown))}: expected [study], [pacing] and "
                         "[[condition]]")
    study = data.get("study")
    if not isinstance(study, Mapping) or "name" not in study:
        raise ValueError("a protocol needs a [study] table with at least name = \"...\"")
    bad = set(study) - _STUDY_KEYS
    if bad:
        raise ValueError(f"[study]: unknown key(s) {', '.join(sorted(bad))} (known: {', '.join(sorted(_STUDY_KEYS))})")

    def whole(key: str, default: int, low: int) -> int:
        value = study.get(key, default)
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise ValueError(f"[study] {key} must be a whole number ≥ {low}, got {value!r}")
        return value

    def number(key: str, default: float, low: float, high: float) -> float:
        value = study.get(key, default)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not low <= value <= high:
            raise ValueError(f"[study] {key} must be a number from {low:g} to {high:g}, got {value!r}")
        return float(value)

    def flag(key: str, default: bool) -> bool:
        value = study.get(key, default)
        if not isinstance(value, bool):
            raise ValueError(f"[study] {key} must be true or false, got {value!r}")
        return value

    start = study.get("start", "paused")
    if start not in ("paused", "countdown"):
        raise ValueError(f"[study] start must be \"paused\" or \"countdown\", got {start!r}")
    participants = study.get("participants", [])
    if not isinstance(participants, list) or not all(isinstance(p, str) and _PARTICIPANT.match(p)
                                                      for p in participants):
        raise ValueError("[study] participants must be a list of IDs (letters, digits, '_', '-', '.')")
    if len(set(participants)) != len(participants):
        raise ValueError("[study] participants lists an ID twice")
    max_steps = study.get("max_steps")
    if max_steps is not None:
        max_steps = whole("max_steps", 1, 1)
    instructions = study.get("instructions", _DEFAULT_INSTRUCTIONS)
    if not isinstance(instructions, str):
        raise ValueError("[study] instructions must be a string")

    pacing = data.get("pacing", {})
    if not isinstance(pacing, Mapping):
        raise ValueError("[pacing] must be a table of env = steps per second")
    for env, fps in pacing.items():
        if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not 0 < fps <= 200:
            raise ValueError(f"[pacing] {env} must be a number of steps per second in (0, 200], got {fps!r}")

    raw_conditions = data.get("condition", [])
    if not isinstance(raw_conditions, list) or not raw_conditions:
        raise ValueError("a protocol needs at least one [[condition]] with env and learner")
    conditions: list[Condition] = []
    for n, raw in enumerate(raw_conditions, 1):
        where = f"[[condition]] {n}"
        if not isinstance(raw, Mapping) or "env" not in raw or "learner" not in raw:
            raise ValueError(f"{where}: needs env = \"...\" and learner = \"...\"")
        bad = set(raw) - {"env", "learner", "preset", "settings"}
        if bad:
            raise ValueError(f"{where}: unknown key(s) {', '.join(sorted(bad))} (known: env, learner, preset, "
                             "settings)")
        try:
            env_name = resolve(str(raw["env"])).name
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
            parsed = {key: parse_setting(LEARNERS[learner].config_type, key, str(value)
                                         if not isinstance(value, str) else value)
                      for key, value in settings.items()}
        except (SettingError, ValueError, TypeError) as exc:
            raise ValueError(f"{where}: {exc}") from None
        if any(c.env == env_name and c.learner == learner for c in conditions):
            raise ValueError(f"{where}: {env_name} × {learner} is already a condition")
        conditions.append(Condition(env_name, learner, preset, parsed))
    protocol = Protocol(
        name=str(study["name"]), conditions=tuple(conditions), seed=whole("seed", 0, 0),
        practice_runs=whole("practice_runs", 2, 0), recorded_runs=whole("recorded_runs", 2, 1),
        episodes=whole("episodes", 10, 1), pacing={str(k): float(v) for k, v in pacing.items()},
        max_steps=max_steps, active_learning=flag("active_learning", False),
        cue_threshold=number("cue_threshold", 0.5, 0.01, 1.0), start=start,
        countdown=number("countdown", 3.0, 0.0, 30.0), questionnaire=flag("questionnaire", True),
        instructions=instructions.strip(), participants=tuple(participants),
        feedback_rate=number("feedback_rate", 0.05, 0.0, 1.0), error_rate=number("error_rate", 0.0, 0.0, 1.0),
    )
    if protocol.active_learning and any(c.learner == "coach" for c in conditions):
        raise ValueError("[study] active_learning asks with the human model's uncertainty, which COACH does not "
                         "have: drop the coach conditions or active learning")
    return protocol


def load_protocol(path: str | Path) -> Protocol:
    """Read a protocol file; a ``ValueError`` in one line, starting with the path."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such protocol file")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    try:
        return parse_protocol(data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


# ------------------------------------------------------------------------------------- order and blinding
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
    if not _PARTICIPANT.match(participant):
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
    ones (Sec. IV-C: two "dummy" runs to get acquainted, then two recorded runs).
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


# ------------------------------------------------------------------------------------------------- running
class _Blinded:
    """The learner under its neutral label: what the dashboard shows names "method A", never the learner."""

    def __init__(self, learner: Any, label: str) -> None:
        self.__dict__["_learner"] = learner
        self.__dict__["name"] = label

    def __getattr__(self, attr: str) -> Any:
        return getattr(self.__dict__["_learner"], attr)

    def __setattr__(self, attr: str, value: Any) -> None:
        setattr(self.__dict__["_learner"], attr, value)


def _namespace(protocol: Protocol, run: StudyRun, teacher: str, keys: Path | None, fps: float | None) -> Any:
    """The arguments ``gpc.app.common`` reads to build this run's learner and teacher."""
    return argparse.Namespace(
        teacher=teacher, keys=keys, correction_hz=10.0, teacher_model=None, credit=None, credit_delay=None,
        fps=fps, seed=run.seed, feedback_rate=protocol.feedback_rate, error_rate=protocol.error_rate,
        delta=0.05, feedback_schedule="constant", active_learning=protocol.active_learning,
    )


def _learner(protocol: Protocol, run: StudyRun, env: Any, ns: Any) -> Any:
    from gpc.app.teacher_options import credit_overrides
    from gpc.registry import LEARNERS, make_learner

    condition = protocol.condition(run.env, run.learner)
    overrides = credit_overrides(ns, env, LEARNERS[run.learner].config_type)
    overrides.update(condition.settings)
    return make_learner(run.learner, env, variant=condition.preset, **overrides)


def _say(text: str, stream: TextIO) -> None:
    stream.write(text + "\n")
    stream.flush()


def _wait_for_space(person: Any, stream: TextIO, message: str) -> bool:
    """Hold until the person presses Space; False if they pressed Escape instead."""
    person.control.paused = True
    _say(message, stream)
    while person.control.paused:
        if person.control.end_session:
            return False
        time.sleep(0.02)
    return not person.control.end_session


def ask_questionnaire(label: str, read: Callable[[str], str], stream: TextIO) -> dict[str, Any]:
    """NASA-TLX raw (six scales, 0–100) and a 1–7 preference, asked in the terminal; Enter alone skips a scale.

    Returns:
        scale → answer (None where skipped) and ``tlx_raw``, the mean of the answered TLX scales.
    """
    _say(f"\nA few questions about the run you just taught with {label} (Enter alone skips a question).", stream)
    answers: dict[str, Any] = {}
    questions = [(key, text, lo, hi, 0, 100) for key, text, lo, hi in TLX_SCALES]
    key, text, lo, hi = PREFERENCE
    questions.append((key, text.format(label=label), lo, hi, 1, 7))
    for key, text, lo, hi, low, high in questions:
        while True:
            try:
                raw = read(f"  {text}\n  {low} = {lo}, {high} = {hi}: ").strip()
            except EOFError:
                raw = ""
            if not raw:
                answers[key] = None
                break
            try:
                value = int(raw)
            except ValueError:
                value = None
            if value is not None and low <= value <= high:
                answers[key] = value
                break
            _say(f"  please answer with a whole number from {low} to {high}, or Enter to skip", stream)
    given = [answers[k] for k, *_ in TLX_SCALES if answers[k] is not None]
    answers["tlx_raw"] = float(np.mean(given)) if given else None
    return answers


def _run_one(protocol: Protocol, run: StudyRun, total: int, participant: str, folder: Path, args: Any,
             person: Any, stream: TextIO, stop: Any) -> dict[str, Any]:
    """Teach one run and store it; returns its row."""
    from gpc.app.common import oracle_for
    from gpc.envs import make_env, resolve
    from gpc.loop import teach

    spec = resolve(run.env)
    env = make_env(spec)
    frame_rate = env.metadata.get("render_fps")
    fps = protocol.pace(run.env, frame_rate) if person is not None else None
    ns = _namespace(protocol, run, "keyboard" if person is not None else "oracle", args.keys, fps)
    try:
        learner = _learner(protocol, run, env, ns)
        teacher = person if person is not None else oracle_for(ns, env, spec)
        observers: list = []
        folder.mkdir(parents=True, exist_ok=True)
        recording = folder / "recording.rrd"
        keys_text = ""
        if person is not None:
            from teachers.keyboard import describe_keymap

            person.keymap = _keymap(args.keys, run.env, env)
            keys_text = describe_keymap(person.keymap)
            if protocol.active_learning:
                from teachers.terminal import QueryCue

                observers.append(QueryCue(protocol.cue_threshold, stream=stream))
        dashboard = None
        if not args.no_record:
            from viz.worker import BackgroundDashboard, DashboardOptions

            viewer = args.viewer if run.kind == "recorded" else "none"
            dashboard = BackgroundDashboard(spec, DashboardOptions(
                save=recording, viewer=viewer, map_size=args.map_size, map_every=1 if person else 5,
                frame_every=1 if person else max(1, round(float(env.metadata.get("render_fps") or 30) / 5)),
                teacher_label="person" if person is not None else "simulated teacher (oracle)",
                keys_text=keys_text, live=fps is not None, blind=True,
                cue_threshold=protocol.cue_threshold if protocol.active_learning and person is not None else None,
                # What the run was, for whoever opens it later; the learner stays behind its label.
                session={"study": protocol.name, "participant": participant, "run": run.index + 1,
                         "label": run.label, "kind": run.kind, "env": run.env, "seed": run.seed,
                         "teacher": "person" if person is not None else "oracle"}))
            observers.append(dashboard)
        if person is not None:
            person.start.new_run(f"run {run.index + 1} of {total} · ", protocol.episodes)
        started = time.time()
        try:
            history = teach(env, _Blinded(learner, run.label), teacher, protocol.episodes, seed=run.seed,
                            observers=observers, stop=stop, max_steps=protocol.max_steps, fps=fps)
        finally:
            if dashboard is not None:
                dashboard.close()
            learner.save(folder / "policy.npz")
    finally:
        env.close()
    # Time taught is what the run takes a person: steps at the protocol's pace, also for an unpaced pilot.
    pace = fps or protocol.pace(run.env, frame_rate)
    episodes = [{
        "episode": e.episode, "return": e.ret, "steps": e.steps, "corrections": int(e.corrections.sum()),
        "person_corrections": sum(src == "person" for c in history.corrections if c.episode == e.episode
                                  for src in c.sources),
        "seconds": e.steps / pace, "wall_seconds": e.wall_time, "interrupted": e.interrupted,
    } for e in history.episodes]
    complete = not history.interrupted and len(history.episodes) == protocol.episodes
    row = {
        "study": protocol.name, "participant": participant, "run": run.index + 1, "run_id": run.run_id,
        "env": run.env, "learner": run.learner, "label": run.label, "kind": run.kind, "repeat": run.repeat,
        "seed": run.seed, "teacher": "oracle" if person is None else "person", "fps": fps,
        "condition": asdict(protocol.condition(run.env, run.learner)), "episodes": episodes,
        "returns": [e["return"] for e in episodes], "corrections": sum(e["corrections"] for e in episodes),
        "time_taught": sum(e["seconds"] for e in episodes), "started": started, "complete": complete,
        "recording": None if args.no_record else "recording.rrd", "policy": "policy.npz", "questionnaire": None,
    }
    _write_json(folder / "run.json", row)
    _write_episodes_csv(folder / "episodes.csv", row)
    return row


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float) + "\n", encoding="utf-8")
    tmp.replace(path)  # a run is finished only when its whole file is there


def _write_episodes_csv(path: Path, row: Mapping[str, Any]) -> None:
    fields = ["participant", "run", "env", "learner", "label", "kind", "repeat", "episode", "return", "steps",
              "corrections", "person_corrections", "seconds"]
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fields, extrasaction="ignore")
        writer.writeheader()
        for e in row["episodes"]:
            writer.writerow({**row, **e})


def finished(folder: Path) -> bool:
    """Whether the run stored in ``folder`` finished."""
    path = folder / "run.json"
    if not path.is_file():
        return False
    try:
        return bool(json.loads(path.read_text(encoding="utf-8")).get("complete"))
    except (json.JSONDecodeError, OSError):
        return False


def run_study(protocol: Protocol, participant: str, out: Path, args: Any, stream: TextIO | None = None,
              read: Callable[[str], str] | None = None) -> int:
    """Walk a participant (or the oracle) through their plan from the first unfinished run; the exit code."""
    stream = stream or sys.stderr
    runs = plan(protocol, participant)
    base = out / participant
    base.mkdir(parents=True, exist_ok=True)
    stored = {"study": protocol.name, "participant": participant, "row": participant_index(protocol, participant),
              "runs": [{**asdict(r), "run_id": r.run_id} for r in runs], "protocol": _protocol_record(protocol)}
    _check_same_plan(base / "plan.json", stored)
    _write_json(base / "plan.json", stored)
    todo = [r for r in runs if not finished(base / r.run_id)]
    if not todo:
        _say(f"{participant} has finished all {plural(len(runs), 'run')} of {protocol.name}.", stream)
        return 0
    person = None
    if args.teacher != "oracle":
        person = _person(args, protocol, todo[0])
    done_now = 0
    try:
        if person is not None:
            first = todo[0].index == 0
            _say(f"\n{protocol.name}\n\n{protocol.instructions}\n" if first else
                 f"\nWelcome back: {plural(len(runs) - len(todo), 'run')} of {len(runs)} are done.", stream)
            if not _wait_for_space(person, stream, "Press Space to begin."):
                return _paused(stream, participant, todo[0])
        else:
            _say(f"piloting {protocol.name} for {participant} with the oracle: "
                 f"{plural(len(todo), 'run')} to go of {len(runs)}", stream)
        with StopFlag() as stop:
            for run in todo:
                if args.max_runs is not None and done_now >= args.max_runs:
                    _say(f"stopping after {plural(done_now, 'run')} as asked; run the same command to go on.",
                         stream)
                    return 0
                screen = (f"\nRun {run.index + 1} of {len(runs)}: {run.kind} {run.repeat} with {run.label} on "
                          f"{run.env}, {plural(protocol.episodes, 'episode')}.")
                if person is not None:
                    if run.index > 0:
                        screen = "\nTake a break if you like." + screen
                    from gpc.envs import make_env, resolve
                    from teachers.keyboard import describe_keymap

                    probe = make_env(resolve(run.env))
                    screen += f"\nThe keys:\n{describe_keymap(_keymap(args.keys, run.env, probe))}"
                    probe.close()
                    if run.kind == "recorded":
                        screen += "\nThis run is recorded."
                _say(screen, stream)
                if person is not None:
                    person.control.end_session = False
                row = _run_one(protocol, run, len(runs), participant, base / run.run_id, args, person, stream,
                               stop)
                if not row["complete"]:
                    if stop.signal is not None:
                        _say(f"\ninterrupted: run {run.index + 1} was not finished and starts over next time.",
                             stream)
                        return EXIT_INTERRUPTED
                    return _paused(stream, participant, run)
                done_now += 1
                returns = row["returns"]
                _say(f"run {run.index + 1} done: {plural(row['corrections'], 'correction')}, last return "
                     f"{returns[-1]:.1f}" if returns else f"run {run.index + 1} done", stream)
                if run.kind == "recorded" and protocol.questionnaire and not args.no_questionnaire \
                        and person is not None:
                    answers = _questionnaire(person, run.label, read, stream)
                    row["questionnaire"] = answers
                    _write_json(base / run.run_id / "questionnaire.json", answers)
                    _write_json(base / run.run_id / "run.json", row)
    finally:
        if person is not None:
            person.close()
    _say(f"\nThank you: {participant} has finished {protocol.name}.", stream)
    return 0


def _protocol_record(protocol: Protocol) -> dict[str, Any]:
    """What of the protocol decides the runs (all of it but the instructions' text), as JSON."""
    record = json.loads(json.dumps(asdict(protocol), default=float))
    record.pop("instructions", None)
    return record


def _check_same_plan(path: Path, now: Mapping[str, Any]) -> None:
    """Refuse to go on with a participant whose stored plan came from another protocol.

    Resuming after the protocol changed would mix runs of two plans in one folder (and in the report): the
    runs a participant finished were made under the old one.
    """
    try:
        before = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return  # a plan cut short before any run started: written anew
    if not isinstance(before, dict):
        return
    changed = []
    old_protocol = before.get("protocol")
    if isinstance(old_protocol, dict):
        changed = [k for k in sorted(set(old_protocol) | set(now["protocol"]))
                   if old_protocol.get(k) != now["protocol"].get(k)]
    old_runs = [r.get("run_id") for r in before.get("runs", []) if isinstance(r, dict)]
    if not changed and old_runs == [r["run_id"] for r in now["runs"]] and before.get("row") == now["row"]:
        return
    what = f" ({', '.join(changed)} changed)" if changed else " (its runs differ)"
    raise CLIError(f"{path} holds {now['participant']}'s plan from another version of the protocol{what}: the "
                   "finished runs were made under it, so going on would mix two plans. Restore the protocol, "
                   "or give this version its own --out")


def _paused(stream: TextIO, participant: str, run: StudyRun) -> int:
    _say(f"\nthe session ended at run {run.index + 1}; run the same command to continue ({participant} "
         "resumes there).", stream)
    return 0


def _questionnaire(person: Any, label: str, read: Callable[[str], str] | None, stream: TextIO) -> dict[str, Any]:
    def from_stdin(prompt: str) -> str:
        stream.write(prompt)
        stream.flush()
        line = sys.stdin.readline()
        if not line:
            raise EOFError
        return line

    suspend = getattr(person, "suspend", None)
    if suspend is None:
        person.control.paused = True  # keys typed into the answers must not correct anything
        try:
            return ask_questionnaire(label, read or from_stdin, stream)
        finally:
            person.control.paused = False
            person.clear()
    with suspend():
        return ask_questionnaire(label, read or from_stdin, stream)


def _person(args: Any, protocol: Protocol, first: StudyRun) -> Any:
    """The person's teacher for the whole session: keyboard (pynput) or terminal.

    Each run's first episode waits for Space; the others begin as the protocol says.
    """
    from gpc.app.common import teacher_for
    from gpc.envs import make_env, resolve
    from teachers.keyboard import EpisodeStart

    spec = resolve(first.env)
    env = make_env(spec)
    try:
        start = EpisodeStart(protocol.start, countdown=protocol.countdown, first="paused")
        ns = _namespace(protocol, first, args.teacher, args.keys,
                        protocol.pace(first.env, env.metadata.get("render_fps")))
        person = teacher_for(ns, env, spec, start=start)
    finally:
        env.close()
    return person


def _keymap(keys: Path | None, env_name: str, env: Any) -> Any:
    """The key map of a run: ``--keys`` or the environment's default (one teacher serves every environment)."""
    from teachers.keyboard import default_keymap, load_keymap

    k = int(env.action_space.shape[0])
    try:
        return load_keymap(keys, k) if keys is not None else default_keymap(env_name, k)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc


# ------------------------------------------------------------------------------------------------ reporting
def load_rows(out: Path) -> list[dict[str, Any]]:
    """Every finished run under ``out`` (``out/<participant>/<run>/run.json``), by participant and run."""
    rows = []
    for path in sorted(out.glob("*/*/run.json")):
        try:
            row = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, OSError) as exc:
            raise ValueError(f"{path}: unreadable ({exc})") from None
        if row.get("complete"):
            rows.append(row)
    return sorted(rows, key=lambda r: (r["participant"], r["run"]))


def paired_test(a: Sequence[float], b: Sequence[float]) -> dict[str, float]:
    """The exact paired permutation (sign-flip) test of mean(a − b) = 0, two-sided.

    With a handful of participants neither the paired t-test's normality nor the Wilcoxon test's large-sample
    approximation can be checked or trusted; flipping the signs of the paired differences in all 2ⁿ ways gives
    the exact null distribution of their mean, uses their sizes (unlike the sign test) and assumes only that,
    without an effect, a difference is as likely positive as negative. The smallest p it can give is 2 / 2ⁿ
    (0.125 with four participants), reported as ``p_min``.

    Returns:
        n, the mean difference, its sample sd, p and p_min (NaN where n = 0).
    """
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    d = d[np.isfinite(d)]
    n = int(d.size)
    if n == 0:
        return {"n": 0, "mean_difference": math.nan, "sd_difference": math.nan, "p": math.nan, "p_min": math.nan}
    observed = abs(d.mean())
    if n <= 16:
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=n)))
    else:  # 2ⁿ too many to list: a seeded Monte Carlo sample of them
        signs = np.random.default_rng(0).choice((1.0, -1.0), size=(200_000, n))
    means = np.abs(signs @ d / n)
    p = float(np.mean(means >= observed - 1e-12 * max(observed, 1.0)))
    return {"n": n, "mean_difference": float(d.mean()), "sd_difference": float(d.std(ddof=1)) if n > 1 else math.nan,
            "p": p, "p_min": float(2.0 / 2**n) if n <= 16 else 0.0}


@dataclass
class _Cell:
    """A condition's recorded runs, per participant (what ``viz.curves.write_curves`` plots)."""

    env: str
    learner: str
    label_: str
    per_participant: dict[str, list[dict]] = field(default_factory=dict)
    study: str = "human study"
    feedback_rate: float = math.nan

    @property
    def label(self) -> str:
        return f"{self.learner} ({self.label_})"

    def curve(self, key: str) -> np.ndarray:
        """``(participants, episodes)``: each participant's mean over their recorded runs."""
        rows = []
        for runs in self.per_participant.values():
            values = np.array([[e[key] for e in r["episodes"]] for r in runs], dtype=np.float64)
            rows.append(values.mean(axis=0))
        width = max((len(r) for r in rows), default=0)
        return np.array([np.pad(r, (0, width - len(r)), constant_values=np.nan) for r in rows])

    def per(self, what: Callable[[dict], float]) -> dict[str, float]:
        """Participant → the mean of ``what`` over their recorded runs."""
        return {p: float(np.mean([what(r) for r in runs])) for p, runs in self.per_participant.items()}


def _final(row: dict) -> float:
    from gpc.stats import walking_mean

    returns = np.asarray(row["returns"], dtype=np.float64)
    return float(walking_mean(returns, 3)[-1]) if returns.size else math.nan


def _ms(values: Sequence[float]) -> str:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return "—"
    return f"{v.mean():.1f} ± {v.std(ddof=1):.1f}" if v.size > 1 else f"{v.mean():.1f}"


def _unfinished(out: Path, rows: list[dict]) -> str:
    """The participants whose plan has runs not finished yet, with how many of them are done ("P5 (1 of 4)")."""
    done: dict[str, int] = {}
    for r in rows:
        done[r["participant"]] = done.get(r["participant"], 0) + 1
    parts = []
    for participant in sorted(done):
        try:
            planned = len(json.loads((out / participant / "plan.json").read_text(encoding="utf-8"))["runs"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if done[participant] < planned:
            parts.append(f"{participant} ({done[participant]} of {planned} runs)")
    return ", ".join(parts)


def report(out: Path, dest: Path | None = None) -> dict[str, Path]:
    """Pool the participants under ``out`` into ``summary.md``, ``runs.csv`` and ``curves.rrd`` (in ``dest``).

    Per condition, over participants (each participant's recorded runs averaged first): the return per episode
    as mean ± sd after the paper's walking mean of 3 (Fig. 9), the final return (that walking mean at the last
    episode), corrections and time taught; and per environment, each pair of learners compared with
    ``paired_test`` over the participants who taught both.
    """
    from gpc.stats import walking_mean

    rows = load_rows(out)
    if not rows:
        raise ValueError(f"{out}: no finished run (expected {out}/<participant>/<run>/run.json)")
    dest = dest or out
    dest.mkdir(parents=True, exist_ok=True)
    tlx = [k for k, *_ in TLX_SCALES]
    fields = ["study", "participant", "run", "run_id", "env", "learner", "label", "kind", "repeat", "seed",
              "teacher", "episodes", "mean_return", "final_return", "returns", "corrections", "person_corrections",
              "time_taught", *tlx, "tlx_raw", "preference"]
    with (dest / "runs.csv").open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fields, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            q = r.get("questionnaire") or {}
            writer.writerow({
                **r, "episodes": len(r["episodes"]), "mean_return": f"{np.mean(r['returns']):.4f}",
                "final_return": f"{_final(r):.4f}", "returns": " ".join(f"{x:.4f}" for x in r["returns"]),
                "person_corrections": sum(e["person_corrections"] for e in r["episodes"]),
                "time_taught": f"{r['time_taught']:.2f}", **{k: q.get(k) for k in (*tlx, "tlx_raw", "preference")},
            })
    cells: dict[tuple[str, str], _Cell] = {}
    for r in rows:
        if r["kind"] != "recorded":
            continue
        cell = cells.setdefault((r["env"], r["learner"]), _Cell(r["env"], r["learner"], r["label"]))
        cell.per_participant.setdefault(r["participant"], []).append(r)
    participants = sorted({r["participant"] for r in rows})
    lines = [f"# {rows[0]['study']}: human-teacher study", "",
             f"{plural(len(participants), 'participant')} ({', '.join(participants)}), "
             f"{plural(len(rows), 'finished run')} ({sum(r['kind'] == 'recorded' for r in rows)} recorded, "
             f"{sum(r['kind'] == 'practice' for r in rows)} practice); teachers: "
             f"{', '.join(sorted({r['teacher'] for r in rows}))}.", "",
             "Every number is over participants (mean ± sample sd), each participant's recorded runs averaged "
             "first. The final return is the walking mean of 3 (the paper's, Sec. V) at the last episode; time "
             "taught counts steps at the protocol's pace (a pilot's too, though it ran faster).", ""]
    unfinished = _unfinished(out, rows)
    if unfinished:
        lines[4:4] = [f"Not finished: {unfinished}; their finished runs are counted.", ""]
    for env in dict.fromkeys(r["env"] for r in rows):
        env_cells = [c for (e, _), c in cells.items() if e == env]
        if not env_cells:
            continue
        lines += [f"## {env}", "", "| learner | shown as | participants | final return | mean return | corrections |"
                  " time taught (s) | raw TLX | preference (1–7) |", "|---|---|---|---|---|---|---|---|---|"]
        for c in env_cells:
            q = c.per(lambda r: (r.get("questionnaire") or {}).get("tlx_raw") or math.nan)
            pref = c.per(lambda r: (r.get("questionnaire") or {}).get("preference") or math.nan)
            lines.append(
                f"| {c.learner} | {c.label_} | {len(c.per_participant)} | {_ms(list(c.per(_final).values()))} | "
                f"{_ms(list(c.per(lambda r: float(np.mean(r['returns']))).values()))} | "
                f"{_ms(list(c.per(lambda r: r['corrections']).values()))} | "
                f"{_ms(list(c.per(lambda r: r['time_taught']).values()))} | {_ms(list(q.values()))} | "
                f"{_ms(list(pref.values()))} |")
        curves = {c.learner: walking_mean(c.curve("return"), 3) for c in env_cells}
        width = max(v.shape[1] for v in curves.values())
        lines += ["", "Return per episode (walking mean of 3; mean ± sd over participants):", "",
                  "| episode | " + " | ".join(curves) + " |", "|---|" + "---|" * len(curves)]
        for t in range(width):
            cols = [_ms(list(v[:, t])) if t < v.shape[1] else "—" for v in curves.values()]
            lines.append(f"| {t + 1} | " + " | ".join(cols) + " |")
        pairs = list(itertools.combinations(env_cells, 2))
        if pairs:
            lines += ["", "Paired comparisons over the participants who taught both (exact sign-flip permutation "
                      "test, two-sided; docs/study.md says why):", "",
                      "| comparison | quantity | n | mean difference | sd | p | smallest possible p |",
                      "|---|---|---|---|---|---|---|"]
            for a, b in pairs:
                for name, what in (("final return", _final), ("corrections", lambda r: r["corrections"])):
                    pa, pb = a.per(what), b.per(what)
                    both = sorted(set(pa) & set(pb))
                    t = paired_test([pa[p] for p in both], [pb[p] for p in both])
                    lines.append(f"| {a.learner} − {b.learner} | {name} | {t['n']} | {t['mean_difference']:.1f} | "
                                 f"{t['sd_difference']:.1f} | {t['p']:.3f} | {t['p_min']:.3f} |")
        lines.append("")
    (dest / "summary.md").write_text("\n".join(lines), encoding="utf-8")
    outputs = {"summary": dest / "summary.md", "runs": dest / "runs.csv"}
    if cells:
        from viz.curves import write_curves

        outputs["curves"] = write_curves(dest / "curves.rrd", list(cells.values()),
                                         quantities=("return", "corrections"), smooth=3)
    return outputs


# ------------------------------------------------------------------------------------------------------ CLI
def add_study(sub: Any) -> None:
    """The ``study`` subcommand and its ``plan``, ``run`` and ``report``."""
    from gpc.app.common import count

    parser = sub.add_parser("study", help="plan, run and report a human-teacher study",
                            description="A human-teacher study as in the paper (Sec. IV-C): see docs/study.md.")
    actions = parser.add_subparsers(dest="study_command", required=True, parser_class=type(parser))
    p = actions.add_parser("plan", help="print the order a participant meets the runs")
    p.add_argument("protocol", type=Path, metavar="PROTOCOL.toml")
    p.add_argument("--participant", required=True, metavar="ID")
    p.add_argument("--reveal", action="store_true", help="also name the hidden learners (for the experimenter)")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    r = actions.add_parser("run", help="walk a participant through the study (resumes where it stopped)")
    r.add_argument("protocol", type=Path, metavar="PROTOCOL.toml")
    r.add_argument("--participant", required=True, metavar="ID")
    r.add_argument("--out", required=True, type=Path, metavar="DIR", help="where the runs are stored")
    r.add_argument("--teacher", default=None, choices=("oracle", "keyboard", "terminal"),
                   help="keyboard: the participant, heard through the X display (the default where there is "
                        "one); terminal: the participant, typing in this terminal (the default elsewhere); "
                        "oracle: a simulated participant, to pilot the study")
    r.add_argument("--keys", type=Path, default=None, metavar="FILE", help="a key map instead of the default")
    r.add_argument("--viewer", default=None, choices=("spawn", "serve", "none"),
                   help="the dashboard of the recorded runs (default: spawn with a display and a person, else none)")
    r.add_argument("--map-size", type=count, default=64, help="grid points per side of the maps (default 64)")
    r.add_argument("--no-record", action="store_true", help="write no recordings (rows and policies only)")
    r.add_argument("--no-questionnaire", action="store_true", help="skip the questions after the recorded runs")
    r.add_argument("--max-runs", type=count, default=None, metavar="N",
                   help="stop after N runs this time (run the command again to continue)")
    o = actions.add_parser("report", help="pool the participants into summary.md, runs.csv and curves.rrd")
    o.add_argument("dir", type=Path, metavar="DIR")
    o.add_argument("--out", type=Path, default=None, metavar="DIR", help="where to write (default: DIR)")


def cmd_study(args: argparse.Namespace) -> int:
    """``gpc study plan|run|report``."""
    from gpc.app.common import has_display, terminal_is_there

    try:
        if args.study_command == "report":
            outputs = report(args.dir, args.out)
            for path in outputs.values():
                print(path)
            return 0
        protocol = load_protocol(args.protocol)
        runs = plan(protocol, args.participant)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    if args.study_command == "plan":
        if args.json:
            print(json.dumps([{**r.public(), **({"learner": r.learner} if args.reveal else {})} for r in runs],
                             indent=2))
        else:
            print(f"{protocol.name}: {args.participant}, {plural(len(runs), 'run')}")
            print(describe_plan(runs, args.reveal))
        return 0
    if args.teacher is None:
        args.teacher = "keyboard" if has_display() else "terminal"
    if args.teacher == "terminal" and not terminal_is_there():
        raise CLIError("the terminal teacher needs this program's input and messages on a terminal; run it in one "
                       "(over SSH: ssh -t), or pilot with --teacher oracle")
    if args.viewer is None:
        args.viewer = "spawn" if has_display() and args.teacher != "oracle" else "none"
    if not 4 <= args.map_size <= 512:
        raise CLIError(f"--map-size must be from 4 to 512, got {args.map_size}")
    return run_study(protocol, args.participant, args.out, args)
