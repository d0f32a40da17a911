"""The kinds of teacher, one entry each, beside the learners' ``gpc.registry.LEARNERS``.

A kind (``TeacherKind``) says what the dashboard calls it, whether a person teaches (then the session is paced
at the task's pace for a person, the keys are shown and credit assignment is on by default), whether an oracle
teaches (then it needs the task's reference controller, and the oracle's options and teacher models apply),
where a person's keys come from, and how to build it. ``Teaching`` is a session's teacher as chosen from
``TeacherOptions``: every command asks it, never a string compared with "keyboard". A new kind of teacher is
one new entry in ``TEACHERS``.
"""

from __future__ import annotations

import dataclasses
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

__all__ = ["PERSON_CREDIT_DELAY", "TEACHERS", "TeacherContext", "TeacherKind", "Teaching", "credit_overrides",
           "credit_seconds", "describe_teacher", "session_clock", "session_pace"]

PERSON_CREDIT_DELAY = 0.3
"""The reaction delay (s) credit assignment assumes when neither ``--credit-delay`` nor a teacher model gives one."""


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
            "terminal", or "" (no person).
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


def _keymap(options: TeacherOptions, context: TeacherContext) -> Any:
    from teachers.keyboard import default_keymap, load_keymap

    k = int(context.env.action_space.shape[0])
    try:
        return load_keymap(options.keys, k) if options.keys is not None else default_keymap(context.spec.name, k)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc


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


def _mixed(options: TeacherOptions, context: TeacherContext) -> Teacher:
    """The oracle, and a person who may override it."""
    from teachers.keyboard import MixedTeacher

    _keymap(options, context)  # a bad key map is refused before the oracle is made, as for a person alone
    oracle = _oracle(options, context)
    return MixedTeacher(oracle, _person(options, context))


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
    "mixed": TeacherKind("mixed", "oracle (and a person)", "the oracle teaches and you may override",
                         person=True, oracle=True, paced=True, credit=True, keys="display", build=_mixed),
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


def credit_seconds(options: TeacherOptions) -> float | None:
    """The reaction delay (s) credit assignment assumes, or None when it is off.

    Credit is on with ``--credit on``, with ``--credit-delay``, or for a kind that credits by default (a
    person). The delay is ``--credit-delay``, else the teacher models' mean delay, else
    ``PERSON_CREDIT_DELAY``.
    """
    from teachers.spec import mean_delay

    on = options.credit == "on" if options.credit is not None else (
        options.credit_delay is not None or TEACHERS[options.teacher].credit)
    if not on:
        return None
    if options.credit_delay is not None:
        return options.credit_delay
    delay = mean_delay(list(options.teacher_model))
    return PERSON_CREDIT_DELAY if delay is None else delay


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
        kind = TEACHERS[options.teacher]
        fallback = kind.keys == "display" and not has_display() and terminal_is_there()
        return cls(kind, options, terminal=kind.keys == "terminal" or fallback, fallback=fallback)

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

    def session(self) -> dict[str, Any]:
        """How the teacher behaves, for the recording's header and ``--json`` (``describe_teacher`` reads it)."""
        o = self.options
        out: dict[str, Any] = {"teacher": self.kind.name}
        if self.fallback:
            out["keys"] = "terminal"
        if self.kind.oracle:
            out.update(feedback_rate=o.feedback_rate, error_rate=o.error_rate, delta=o.delta,
                       feedback_schedule=o.feedback_schedule, active_learning=bool(o.active_learning))
        if o.teacher_model:
            out["teacher_model"] = [repr(m) for m in o.teacher_model]
        return out


def describe_teacher(session: dict) -> str:
    """The teacher in words, from a session's header (``gpc inspect`` and the first line of ``gpc teach``).

    The kind; for an oracle γ and e, δ and the schedule where they are not the defaults, active learning, the
    teacher models; where a person's keys come from when the terminal stood in for the X display; and credit
    assignment with its delay.
    """
    teacher = str(session.get("teacher") or "")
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
    if session.get("credit_delay_steps"):
        seconds = session.get("credit_delay_seconds")
        teacher += (f", credit {session['credit_delay_steps']} steps"
                    + (f" ({seconds:g} s)" if seconds is not None else "") + " back")
    return teacher
