"""The kinds of teacher, one entry each, beside the learners' ``gpc.registry.LEARNERS``.

A kind (``TeacherKind``) says what the dashboard calls it, whether a person teaches (then the session is paced
at the task's pace for a person, the keys are shown and credit assignment is on by default), whether an oracle
teaches (then it needs the task's reference controller, and the oracle's options and teacher models apply),
where a person's keys come from (the X display, this terminal or a gamepad; for the oracle with a person, the
kind of ``--person``), and how to build it. ``Teaching`` is a session's teacher as chosen from
``TeacherOptions``: every command asks it, never a string compared with "keyboard". A new kind of teacher is
one new entry in ``TEACHERS``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gpc.app.common import CLIError, has_display, terminal_is_there
from gpc.envs import EnvSpec, person_pace
from gpc.protocols import Teacher
from gpc.settings import SettingError

if TYPE_CHECKING:
    from gpc.app.options import TeacherOptions

__all__ = ["FIXED_CREDIT_DELAY", "PERSON_CREDIT_DELAY", "TEACHERS", "TeacherContext", "TeacherKind", "Teaching",
           "auto_credit", "credit_overrides", "credit_seconds", "describe_controls", "describe_teacher", "pad_info",
           "person_kind", "person_map", "session_clock", "session_pace"]

PERSON_CREDIT_DELAY: float | str = "auto"
"""The reaction delay credit assignment assumes when ``--credit-delay`` does not give one: "auto", the learner
estimates it (``gpc.credit``). Nobody tells a learner a person's delay, and a simulated teacher's (a
``--teacher-model`` delay) is not told either. On Lunar Lander (dev seeds 1000-1009, γ 0.2, 50 episodes, 30
evaluation episodes) against the fixed FIXED_CREDIT_DELAY: a teacher at 0.5 ± 0.1 s 180.3 ± 59.2 against
−3.2 ± 12.2, at 0.2 ± 0.05 s 242.6 ± 17.2 against 219.8 ± 25.5, at exactly 0.3 s 235.7 ± 30.5 against
248.8 ± 22.1 (the fixed delay is right there), the human-like teacher over 9000 steps 132.7 ± 56.5 against
132.0 ± 54.0."""

FIXED_CREDIT_DELAY = 0.3
"""The delay (s) assumed for a learner that cannot estimate one (COACH), when ``--credit-delay`` gives none: the
middle of the 0.2–0.6 s in which TAMER (Knox & Stone 2009) credits a person's feedback."""

AUTO_MAX_DELAY = 1.5
"""With ``--credit-delay auto``, the longest delay (s) the learner's estimate considers."""


@dataclass(frozen=True)
class TeacherContext:
    """What building a teacher needs besides its options.

    Attributes:
        env: the session's env.
        spec: its spec.
        seed: seeds the oracle and the teacher models.
        clock: steps per second at which a delay in seconds becomes steps.
        start: how a person's episodes begin (``teachers.keyboard.EpisodeStart``).
        terminal: a person's keys are read from this terminal.
    """

    env: Any
    spec: EnvSpec
    seed: int
    clock: float
    start: Any = None
    terminal: bool = False


@dataclass(frozen=True)
class TeacherKind:
    """One kind of teacher.

    Attributes:
        name: its ``--teacher`` name.
        label: who teaches, as the dashboard says it.
        help: what it is, for ``--help``.
        person: a person teaches: the keys are shown and the frames drawn for them.
        oracle: an oracle teaches (alone or beside a person): it needs a reference controller, and γ, e, δ, the
            schedule, active learning and teacher models apply.
        paced: the session runs at a person's pace on the task unless ``--fps`` says otherwise (else unpaced).
        credit: credit assignment is on unless ``--credit off``.
        keys: where a person's keys come from: "display" (the X display, or this terminal when there is none),
            "terminal", "pad" (a gamepad), "person" (those of the ``--person`` kind: the oracle with a person),
            or "" (no person).
        build: the teacher from the options and the context.
    """

    name: str
    label: str
    help: str
    person: bool
    oracle: bool
    paced: bool
    credit: bool
    keys: str
    build: Callable[[TeacherOptions, TeacherContext], Teacher]


def _oracle(options: TeacherOptions, context: TeacherContext) -> Teacher:
    """The oracle of ``--feedback-rate``, ``--error-rate``, ``--delta``, ``--feedback-schedule`` and AL.

    The teacher models of ``--teacher-model`` go on top, at the session's clock.
    """
    from teachers import ModelledTeacher, OracleTeacher, parse_schedule

    try:
        schedule = parse_schedule(options.feedback_schedule, options.feedback_rate)
        oracle = OracleTeacher.for_env(context.spec.name, context.env, feedback_rate=schedule,
                                       error_rate=options.error_rate, delta=options.delta, seed=context.seed,
                                       active_learning=options.active_learning)
        if not options.teacher_model:
            return oracle
        return ModelledTeacher(oracle, list(options.teacher_model), fps=context.clock, seed=context.seed)
    except (ValueError, SettingError) as exc:
        raise CLIError(str(exc)) from exc


def person_kind(options: TeacherOptions) -> TeacherKind:
    """The kind whose keys a person teaches with: the teacher's own, or with the oracle the one of ``--person``."""
    kind = TEACHERS[options.teacher]
    return TEACHERS[options.person or "keyboard"] if kind.keys == "person" else kind


def person_map(options: TeacherOptions, env_name: str, action_dim: int) -> Any:
    """A person's map on a task; a bad map is a ``CLIError``.

    For a gamepad ``--pad-map``, else the task's default pad map; for keys ``--keys``, else the task's default key
    map.
    """
    if person_kind(options).keys == "pad":
        from teachers.gamepad import default_padmap as default
        from teachers.gamepad import load_padmap as load

        given = options.pad_map
    else:
        from teachers.keyboard import default_keymap as default
        from teachers.keyboard import load_keymap as load

        given = options.keys
    try:
        return load(given, action_dim) if given is not None else default(env_name, action_dim)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc


def _keymap(options: TeacherOptions, context: TeacherContext) -> Any:
    return person_map(options, context.spec.name, int(context.env.action_space.shape[0]))


def _person(options: TeacherOptions, context: TeacherContext) -> Teacher:
    """A person on the keyboard (pynput, through the X display) or in this terminal."""
    from teachers.keyboard import KeyboardTeacher, KeyboardUnavailable
    from teachers.terminal import TerminalTeacher, TerminalUnavailable

    keymap = _keymap(options, context)
    try:
        if context.terminal:
            return TerminalTeacher(keymap, start=context.start)
        return KeyboardTeacher(keymap, correction_hz=options.correction_hz, start=context.start)
    except KeyboardUnavailable as exc:
        raise CLIError(f"{exc}, or --teacher terminal to type the keys in a terminal") from exc
    except (ValueError, TerminalUnavailable) as exc:
        raise CLIError(str(exc)) from exc


def _gamepad(options: TeacherOptions, context: TeacherContext) -> Teacher:
    """A person on a gamepad (SDL's game controllers through pygame-ce; no display needed)."""
    from teachers.gamepad import GamepadTeacher, GamepadUnavailable

    padmap = _keymap(options, context)
    try:
        return GamepadTeacher(padmap, correction_hz=options.correction_hz, pad=options.pad, start=context.start)
    except GamepadUnavailable as exc:
        raise CLIError(str(exc)) from exc


def _mixed(options: TeacherOptions, context: TeacherContext) -> Teacher:
    """The oracle, and a person who may override it (on the keys of ``--person``)."""
    from teachers.keyboard import MixedTeacher

    _keymap(options, context)  # a bad map is refused before the oracle is made, as for a person alone
    oracle = _oracle(options, context)
    return MixedTeacher(oracle, person_kind(options).build(options, context))


TEACHERS: dict[str, TeacherKind] = {
    "oracle": TeacherKind("oracle", "simulated teacher (oracle)",
                          "a simulated teacher that compares with a reference controller",
                          person=False, oracle=True, paced=False, credit=False, keys="", build=_oracle),
    "keyboard": TeacherKind("keyboard", "person",
                            "you, with the arrow keys (needs an X display; without one, in a terminal, the terminal "
                            "teacher takes over)",
                            person=True, oracle=False, paced=True, credit=True, keys="display", build=_person),
    "terminal": TeacherKind("terminal", "person",
                            "you, typing the keys in this terminal (over SSH or on Wayland; each press one "
                            "correction)",
                            person=True, oracle=False, paced=True, credit=True, keys="terminal", build=_person),
    "gamepad": TeacherKind("gamepad", "person (gamepad)",
                           "you, with a gamepad's d-pad or left stick (SDL through pygame-ce: no display needed; "
                           "--pad-map, --pad)",
                           person=True, oracle=False, paced=True, credit=True, keys="pad", build=_gamepad),
    "mixed": TeacherKind("mixed", "oracle (and a person)", "the oracle teaches and you may override (on the keys "
                         "of --person)", person=True, oracle=True, paced=True, credit=True, keys="person",
                         build=_mixed),
}


def session_pace(kind: str, fps: float | None, env_name: str, env: Any) -> float | None:
    """The session's steps per second: ``--fps``, else a person's pace on the task for a paced kind, else None."""
    if fps is not None:
        return float(fps)
    if TEACHERS[kind].paced:
        return person_pace(env_name, env.metadata.get("render_fps"))
    return None


def session_clock(kind: str, fps: float | None, env_name: str, env: Any) -> float:
    """The steps per second at which a delay in seconds becomes steps.

    The session's pace, else the env's frame rate (an unpaced session runs on the env's own clock).
    """
    return session_pace(kind, fps, env_name, env) or float(env.metadata.get("render_fps") or 30)


def credit_seconds(options: TeacherOptions) -> float | str | None:
    """The reaction delay (s) credit assignment assumes, "auto" where the learner estimates it, or None when off.

    Credit is on with ``--credit on``, with ``--credit-delay``, or for a kind that credits by default (a
    person). The delay is ``--credit-delay``, else ``PERSON_CREDIT_DELAY`` ("auto"): never the teacher model's
    delay, which only the simulated teacher knows.
    """
    on = options.credit == "on" if options.credit is not None else (
        options.credit_delay is not None or TEACHERS[options.teacher].credit)
    if not on:
        return None
    if options.credit_delay is not None:
        return options.credit_delay
    return PERSON_CREDIT_DELAY


def auto_credit(clock: float) -> dict[str, Any]:
    """GPC's settings for a delay it estimates itself, at a session clock of ``clock`` steps per second."""
    return {"credit_auto": True, "credit_max_delay": max(1, math.ceil(AUTO_MAX_DELAY * clock)),
            "credit_delay": int(round(FIXED_CREDIT_DELAY * clock))}


def credit_overrides(options: TeacherOptions, config_type: type, clock: float) -> dict[str, Any]:
    """The learner settings that ``--credit`` and ``--credit-delay`` ask for (empty when credit is off).

    The delay of ``credit_seconds``, in steps at ``clock``. GPC takes ``credit_delay`` in steps; COACH takes the same
    delay and credits a window of one step there (its own credit assigner, Celemin & Ruiz-del-Solar 2019). A
    learner without such settings is refused.
    """
    seconds = credit_seconds(options)
    if seconds is None:
        return {}
    names = {f.name for f in dataclasses.fields(config_type)}
    if "credit_delay" not in names:
        raise CLIError(f"--credit: the {config_type.__name__} learner has no credit assignment")
    if seconds == "auto" and "credit_auto" not in names:
        if options.credit_delay is not None:  # asked for: say it cannot be
            raise CLIError(f"--credit-delay auto: the {config_type.__name__} learner cannot estimate the teacher's "
                           "delay; give it in seconds (--credit-delay 0.3)")
        seconds = FIXED_CREDIT_DELAY  # the default, for a learner that cannot estimate it
    if seconds == "auto":
        # FIXED_CREDIT_DELAY is assumed until the estimate rests on a few episodes (GPCConfig.credit_auto_episodes):
        # the same for every teacher, not the teacher's own.
        return auto_credit(clock)
    steps = int(round(seconds * clock))
    most = getattr(next(f for f in dataclasses.fields(config_type) if f.name == "credit_delay").metadata.get(
        "constraint"), "high", None)
    if most is not None and steps > most:  # said in the user's terms: seconds at the session's clock
        raise CLIError(f"--credit-delay {seconds:g} s is {steps} steps at {clock:g} steps/s; credit reaches back at "
                       f"most {most} steps ({most / clock:.3g} s here): give a shorter delay")
    overrides: dict[str, Any] = {"credit_delay": steps}
    if "credit_assignment" in names:  # COACH: a window of one step at the delay
        overrides["credit_assignment"] = 1
    return overrides


@dataclass(frozen=True)
class Teaching:
    """A session's teacher as chosen: its kind, its options, and where a person's keys come from.

    Attributes:
        kind: the kind (``TEACHERS``).
        options: its options.
        terminal: a person's keys are read from this terminal.
        fallback: ... because the kind listens to the X display and there is none, but a terminal (over SSH, on
            a console): the terminal teacher takes over, and the session says so.
    """

    kind: TeacherKind
    options: TeacherOptions
    terminal: bool = False
    fallback: bool = False

    @classmethod
    def choose(cls, options: TeacherOptions) -> Teaching:
        """The teacher of ``options``, with the terminal for the X display where there is none."""
        kind, keys = TEACHERS[options.teacher], person_kind(options).keys
        fallback = keys == "display" and not has_display() and terminal_is_there()
        return cls(kind, options, terminal=keys == "terminal" or fallback, fallback=fallback)

    def build(self, env: Any, spec: EnvSpec, seed: int, clock: float, start: Any = None) -> Teacher:
        """The teacher itself.

        A person's episodes begin as ``start`` says (default: the first as ``--start`` says, a countdown unless
        told otherwise, every later one after Space).
        """
        if self.fallback:
            instead = ("the oracle teaches, and you may override it from this terminal" if self.kind.oracle
                       else "reading your keys from this terminal instead (as --teacher terminal does)")
            print(f"gpc: no X display here: {instead}", file=sys.stderr)
        if start is None and self.kind.person:
            from teachers.keyboard import EpisodeStart

            start = EpisodeStart("paused", first=self.options.start)
        context = TeacherContext(env, spec, seed, clock, start, self.terminal)
        return self.kind.build(self.options, context)

    def session(self, teacher: Any = None) -> dict[str, Any]:
        """How the teacher behaves, for the recording's header and ``--json`` (``describe_teacher`` reads it).

        With the ``teacher`` built: the gamepad a person teaches with (its name, GUID and how SDL reads it).
        """
        o = self.options
        out: dict[str, Any] = {"teacher": self.kind.name}
        if o.person is not None:
            out["person"] = o.person
        if self.fallback:
            out["keys"] = "terminal"
        pad = pad_info(teacher)
        if pad is not None:
            out["pad"] = pad
        if self.kind.oracle:
            out.update(feedback_rate=o.feedback_rate, error_rate=o.error_rate, delta=o.delta,
                       feedback_schedule=o.feedback_schedule, active_learning=bool(o.active_learning))
        if o.teacher_model:
            out["teacher_model"] = [repr(m) for m in o.teacher_model]
        return out

    @staticmethod
    def outcome(teacher: Any) -> dict[str, Any]:
        """What only the session's end knows of its teacher: how often a person's gamepad was unplugged."""
        person = getattr(teacher, "person", teacher)
        return {"pad_unplugged": int(person.unplugged)} if hasattr(person, "pad_info") else {}


def pad_info(teacher: Any) -> dict[str, str] | None:
    """The gamepad a person teaches with (name, GUID and how SDL reads it), or None for any other teacher."""
    person = getattr(teacher, "person", teacher)
    return person.pad_info() if hasattr(person, "pad_info") else None


def describe_controls(teacher: Any, fps: float | None = None) -> tuple[str, str]:
    """A person's controls for the terminal and the dashboard: a heading, and the map as lines.

    A gamepad is named (name, how SDL reads it, GUID) and its map marks the controls this pad lacks; keys are
    described by their map. ``fps``: the session's pace, said in the heading.
    """
    person = getattr(teacher, "person", teacher)
    pace = f"{fps:g} steps per second" if fps is not None else ""
    if hasattr(person, "pad_info"):
        return (f"the gamepad {person.pad_name!r} ({person.pad_api}, GUID {person.pad_guid}"
                + (f"; {pace})" if pace else ")"), person.describe())
    from teachers.keyboard import describe_keymap

    return f"the keys ({pace})" if pace else "the keys", describe_keymap(person.keymap)


def describe_teacher(session: dict) -> str:
    """The teacher in words, from a session's header (``gpc inspect`` and the first line of ``gpc teach``).

    The kind; for an oracle γ and e, δ and the schedule where they are not the defaults, active learning, the
    teacher models; where a person's keys come from when the terminal stood in for the X display; and credit
    assignment with its delay.
    """
    teacher = str(session.get("teacher") or "")
    pad = session.get("pad") if isinstance(session.get("pad"), dict) else None
    pad_words = f"{pad.get('name')!r}, read as a {pad.get('api')}" if pad else ""
    if session.get("person"):
        where = {"terminal": "in this terminal", "gamepad": "on the gamepad"}.get(session["person"], "on the keyboard")
        teacher += f" (a person {where}{' ' + pad_words if pad else ''})"
    elif pad:
        teacher += f" (pad {pad_words})"
    if pad and session.get("pad_unplugged"):
        teacher += f", unplugged {session['pad_unplugged']} times"
    if session.get("keys") == "terminal":
        teacher += " (keys from this terminal: no X display)"
    if session.get("feedback_rate") is not None:
        teacher += f" γ {session['feedback_rate']:g}, e {session.get('error_rate') or 0:g}"
        if session.get("delta") is not None and session["delta"] != 0.05:
            teacher += f", δ {session['delta']:g}"
        if session.get("feedback_schedule") not in (None, "constant"):
            teacher += f", schedule {session['feedback_schedule']}"
        if session.get("active_learning"):
            teacher += ", active learning"
    if session.get("teacher_model"):
        teacher += " with " + " + ".join(session["teacher_model"])
    if session.get("credit") == "auto":
        teacher += ", credit at the delay the learner estimates"
    elif session.get("credit_delay_steps"):
        seconds = session.get("credit_delay_seconds")
        teacher += (f", credit {session['credit_delay_steps']} steps"
                    + (f" ({seconds:g} s)" if seconds is not None else "") + " back")
    return teacher
