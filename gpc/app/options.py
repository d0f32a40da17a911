"""Typed option groups: each flag declared once, with its ``gpc.settings`` constraint, read into a frozen group.

Rerun's examples read their flags with ``script_add_args(parser)`` and ``script_setup(args)``, CleanRL's scripts
into one ``Args`` dataclass. Here each group (``SessionOptions``, ``LearnerOptions``, ``TeacherOptions``,
``ViewOptions``, ``OutputOptions``) is a frozen dataclass whose fields are made with ``option``: the flag, its
help and how argparse reads it, and the constraint its value must meet. ``Group.add_to(parser)`` adds the
flags; ``Group.from_args(namespace)`` reads them once, and checks every constraint (a ``CLIError`` that names
the flag). A command reads its groups at its top and hands them on: nothing below it sees an
``argparse.Namespace``, and a new option is one new field. ``read_table`` reads a TOML table the same way
(a study's protocol).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from gpc.app.common import CLIError, count, plural, probability, ranged, setting_pair
from gpc.app.registry import TEACHERS, person_kind
from gpc.registry import learner_names
from gpc.settings import Constraint, Integer, Real, SettingError
from teachers.spec import HUMAN, MODEL_KEYS, parse_teacher_model

__all__ = [
    "Duration",
    "LearnerOptions",
    "OptionGroup",
    "OrNone",
    "OutputOptions",
    "SessionOptions",
    "TeacherOptions",
    "Text",
    "ViewOptions",
    "option",
    "read_table",
]


# ------------------------------------------------------------------------------------------ constraints
@dataclass(frozen=True)
class OrNone(Constraint):
    """A value that meets ``inner``, or None (the option is not given)."""

    inner: Constraint

    def convert(self, name: str, value: Any) -> Any:
        """None as it is, anything else through ``inner``."""
        return None if value is None else self.inner.convert(name, value)

    def text(self) -> str:
        """What ``inner`` expects."""
        return self.inner.text()


@dataclass(frozen=True)
class Text(Constraint):
    """A string; ``strip`` removes the whitespace around it."""

    strip: bool = False

    def convert(self, name: str, value: Any) -> str:
        """The string (stripped, with ``strip``)."""
        if not isinstance(value, str):
            raise self._fail(name, value)
        return value.strip() if self.strip else value

    def parse(self, name: str, text: str) -> str:
        """Command-line text is already a string."""
        return self.convert(name, text)

    def text(self) -> str:
        """"a string"."""
        return "a string"


@dataclass(frozen=True)
class Duration(Constraint):
    """A number of seconds > 0; ``inf`` (never) too."""

    def convert(self, name: str, value: Any) -> float:
        """The seconds as a float."""
        if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value) or value <= 0:
            raise self._fail(name, value)
        return float(value)

    def text(self) -> str:
        """"a number > 0"."""
        return "a number > 0"


def read_table(cls: type, table: Mapping[str, Any], where: str) -> dict[str, Any]:
    """The values of a TOML table for the declared fields of ``cls``, each converted by its constraint.

    Args:
        cls: a dataclass whose fields carry a ``constraint`` (``gpc.settings.setting``); the others are not read.
        table: the table.
        where: the table's name in messages ("[study]").

    Raises:
        ValueError: in one line, for an unknown key or a value its constraint refuses.
    """
    fields = {f.name: f.metadata["constraint"] for f in dataclasses.fields(cls) if "constraint" in f.metadata}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(fields))})")
    values = {}
    for key, value in table.items():
        constraint = fields[key]
        try:
            values[key] = constraint.convert(key, value)
        except SettingError:
            raise ValueError(f"{where} {key} must be {constraint.text()}, got {value!r}") from None
    return values


# ------------------------------------------------------------------------------------------ the groups
def option(default: Any, help: str, *, flag: str | None = None, type: Callable[[str], Any] | None = None,
           metavar: str | None = None, choices: Iterable[Any] | None = None, action: str | None = None,
           constraint: Constraint | None = None, message: str = "", positional: bool = False,
           required: bool = False) -> Any:
    """A field of an option group: how the command line gives it, and what its value must be.

    Args:
        default: the value when the flag is not given.
        help: the flag's help text.
        flag: the flag (default: ``--`` and the field's name with dashes).
        type: how argparse reads the text (its message is argparse's one line, exit code 2).
        metavar: the value's name in the help.
        choices: the values argparse accepts.
        action: "store_true" for a switch, "append" for a repeatable flag (its values become a tuple).
        constraint: what the value must meet once read (``gpc.settings``), checked when the group is made.
        message: the refusal's words, with ``{flag}`` and ``{value}`` (default: "FLAG must be WHAT, got VALUE").
        positional: a positional argument instead of a flag.
        required: the flag must be given.
    """
    cli = {"help": help, "flag": flag, "type": type, "metavar": metavar, "action": action, "message": message,
           "choices": tuple(choices) if choices is not None else None, "positional": positional,
           "required": required}
    metadata: dict[str, Any] = {"cli": cli, "doc": help}
    if constraint is not None:
        metadata["constraint"] = constraint
    return dataclasses.field(default=default, metadata=metadata)


def _flag(f: dataclasses.Field) -> str:
    cli = f.metadata["cli"]
    return f.name if cli["positional"] else cli["flag"] or "--" + f.name.replace("_", "-")


class OptionGroup:
    """The base of an option group: a frozen dataclass whose fields are ``option``s.

    ``title`` names the group in ``--help``; a subclass declares fields and, where values depend on each other,
    checks them in ``check``.
    """

    title: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, list):  # a repeatable flag's values
                value = tuple(value)
                object.__setattr__(self, f.name, value)
            constraint = f.metadata.get("constraint")
            if constraint is None:
                continue
            try:
                object.__setattr__(self, f.name, constraint.convert(f.name, value))
            except SettingError:
                cli = f.metadata["cli"]
                words = cli["message"] or "{flag} must be " + constraint.text() + ", got {value}"
                raise CLIError(words.format(flag=_flag(f), value=value)) from None
        self.check()

    def check(self) -> None:
        """Checks across fields (a ``CLIError``); none by default."""

    @classmethod
    def add_to(cls, parser: argparse.ArgumentParser, only: Iterable[str] | None = None,
               help: Mapping[str, str] | None = None, defaults: Mapping[str, Any] | None = None,
               choices: Mapping[str, Iterable[Any]] | None = None) -> None:
        """Add the group's flags to ``parser``, as an argument group of its own.

        Args:
            parser: the command's parser.
            only: the fields to add (default: all).
            help: per field, this command's help text instead of the group's.
            defaults: per field, this command's default.
            choices: per field, the values this command takes.
        """
        wanted = None if only is None else set(only)
        target = parser.add_argument_group(cls.title) if cls.title else parser
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            if wanted is not None and f.name not in wanted:
                continue
            cli = f.metadata["cli"]
            kwargs: dict[str, Any] = {"help": (help or {}).get(f.name, cli["help"])}
            default = (defaults or {}).get(f.name, f.default)
            if cli["action"] == "store_true":
                kwargs["action"] = "store_true"
            elif cli["action"] == "append":
                kwargs.update(action="append", default=list(default or ()))
            else:
                kwargs["default"] = default
            for key in ("type", "metavar"):
                if cli[key] is not None:
                    kwargs[key] = cli[key]
            given = (choices or {}).get(f.name, cli["choices"])
            if given is not None:
                kwargs["choices"] = tuple(given)
            if cli["positional"]:
                kwargs.pop("default", None)
                target.add_argument(f.name, **kwargs)
            else:
                target.add_argument(_flag(f), dest=f.name, required=cli["required"], **kwargs)

    @classmethod
    def from_args(cls, namespace: argparse.Namespace, **given: Any) -> Any:
        """The group from a parsed command line (flags it does not have keep their defaults), ``given`` on top."""
        values = vars(namespace)
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        return cls(**{**{name: values[name] for name in names if name in values}, **given})


_PORT = ranged(int, 1, 65535, "a port number")


def _memory_limit(text: str) -> str:
    """``--memory-limit``: Rerun's size for it (``viz.memory.parse_memory_limit``), or argparse's one line."""
    from viz.memory import parse_memory_limit

    try:
        return parse_memory_limit(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
_POSITIVE = Real(0.0, None, low_open=True)


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds ≥ 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a number of seconds ≥ 0, got {text}")
    return value


def _seconds_or_auto(text: str) -> float | str:
    return "auto" if text.strip() == "auto" else _seconds(text)


def _models(text: str) -> tuple[Any, ...]:
    try:
        return tuple(parse_teacher_model(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--teacher-model: ")) from None


@dataclass(frozen=True)
class SessionOptions(OptionGroup):
    """What ``gpc teach`` teaches: the env, how long, the seed, the pace, what it reports."""

    title: ClassVar[str] = "the session"

    env: str = option("", "pendulum, cartpole, lunarlander, or any gymnasium id with a Box action space",
                      positional=True, metavar="ENV")
    episodes: int | None = option(None, "episodes to teach, at least 1 (default 10; with --total-steps, as many as "
                                        "the budget allows)", type=count, constraint=OrNone(Integer(1)),
                                  message="{flag} must be at least 1 to teach, got {value}")
    total_steps: int | None = option(
        None, "stop teaching after this many steps in all, the episode under way ending there (ten minutes of a "
              "person at 15 steps per second are 9000)", type=count, metavar="N", constraint=OrNone(Integer(1)),
        message="{flag} is a budget of steps and must be at least 1, got {value}")
    seed: int = option(0, "seeds the env, the teacher and the learner (a whole number ≥ 0; default 0)", type=count)
    max_steps: int | None = option(
        None, "cap every episode at this many steps", type=count, constraint=OrNone(Integer(1)),
        message="{flag} caps every episode at that many steps and must be at least 1, got {value} (leave it out "
                "for the environment's own limit)")
    fps: float | None = option(
        None, "pace the session at this many steps per second (default: a person's pace on the task when a "
              "person teaches (keyboard, terminal, gamepad or mixed), see `gpc envs`; unpaced, as fast as it "
              "computes, for the oracle alone); lower it to give yourself more time", type=float,
        constraint=OrNone(_POSITIVE),
        message="{flag} must be a positive number of steps per second, got {value}")
    eval_episodes: int = option(0, "after teaching, evaluate the policy without feedback on this many episodes "
                                   "(default 0: none)", type=count)
    quiet: bool = option(False, "no progress output", action="store_true")
    json: bool = option(False, "print one JSON object with the session's results on stdout (the rest goes to "
                               "stderr)", action="store_true")

    def check(self) -> None:
        """Ten episodes unless told otherwise (a step budget alone runs as many as it allows)."""
        if self.episodes is None and self.total_steps is None:
            object.__setattr__(self, "episodes", 10)

    def length(self) -> str:
        """How long the session is, in words."""
        if self.total_steps is None:
            return plural(self.episodes, "episode")
        budget = plural(self.total_steps, "step")
        return budget if self.episodes is None else f"{plural(self.episodes, 'episode')} or {budget}"

@dataclass(frozen=True)
class LearnerOptions(OptionGroup):
    """Which learner, from which preset, with which settings changed; or a saved one to go on with."""

    title: ClassVar[str] = "the learner"

    learner: str | None = option(None, "gpc (custom input scaling; the default), gpc-ns (normalized scaling) or the "
                                       "coach baseline", choices=learner_names())
    preset: str | None = option(None, "tuned presets (the default), the paper's Table II values, or a preset file "
                                      "(TOML) as `gpc tune` writes it", metavar="tuned|paper|FILE")
    settings: tuple[tuple[str, str], ...] = option(
        (), "override a learner setting, e.g. --set constant_rate=0.1 (repeatable; booleans are true/false/1/0; "
            "--help-settings lists them)", flag="--set", type=setting_pair, action="append", metavar="KEY=VALUE")
    no_alr: bool = option(False, "switch the adaptive learning rate off: every correction moves the action by the "
                                 "fixed rate r_c (setting fixed_rate); not to be confused with constant_rate c_r, "
                                 "the floor added to σ_p + σ_h by the adaptive rate", action="store_true")
    policy_in: Path | None = option(None, "continue teaching a saved learner", type=Path, metavar="PATH.npz")

    def given(self) -> list[str]:
        """The flags that choose or change a new learner's settings, of those given."""
        return [flag for flag, value in (("--set", self.settings), ("--no-alr", self.no_alr),
                                         ("--preset", self.preset), ("--learner", self.learner)) if value]


@dataclass(frozen=True)
class TeacherOptions(OptionGroup):
    """Who teaches and how: a kind of ``gpc.app.registry.TEACHERS``, and its options.

    The oracle's protocol (γ, e, δ, schedule, active learning), teacher models on top of it, a person's keys and
    how their episodes begin, and the learner's credit assignment.
    """

    title: ClassVar[str] = "the teacher"

    teacher: str = option("oracle", "; ".join(f"{name}: {kind.help}" for name, kind in TEACHERS.items()),
                          choices=tuple(TEACHERS))
    keys: Path | None = option(None, "a key map (TOML or JSON: key = [action dimension, +1 or -1]) instead of the "
                                     "default", type=Path, metavar="FILE")
    pad_map: Path | None = option(None, "a gamepad's map (TOML or JSON: control = [action dimension, +1 or -1], "
                                        "dead_zone, [session]) instead of the default", type=Path, metavar="FILE")
    pad: str | None = option(None, "which gamepad teaches when several are connected: part of its name or its GUID "
                                   "(default: the first)", metavar="NAME")
    person: str | None = option(None, "with --teacher mixed: who overrides the oracle, on the keyboard (the "
                                      "default), in this terminal or on a gamepad",
                                choices=tuple(n for n, k in TEACHERS.items() if k.person and not k.oracle))
    correction_hz: float = option(10.0, "how often a held key or gamepad control corrects, per second (default 10)",
                                  type=float, constraint=_POSITIVE,
                                  message="{flag} must be a positive number, got {value}")
    start: str = option("countdown", "when a person teaches: how the first episode begins (a 3-second countdown, "
                                     "waiting for Space, a gamepad's Start, or at once); every later episode waits "
                                     "for it (default countdown)", choices=("countdown", "paused", "now"))
    feedback_rate: float = option(0.05, "γ: the oracle's probability of correcting a wrong action (default 0.05, "
                                        "the paper's)", type=probability)
    error_rate: float = option(0.0, "e: the probability that a correction points the wrong way (default 0)",
                               type=probability)
    delta: float = option(0.05, "the oracle's dead-zone as a fraction of each action's range (default 0.05)",
                          type=probability)
    feedback_schedule: str = option("constant", "constant; exp:TAU for γ·exp(-TAU·episode) as in D-COACH; "
                                                "linear:EPISODES for a linear decay to 0 as in PPMP (default "
                                                "constant)", metavar="SCHEDULE")
    active_learning: bool = option(False, "the oracle corrects with the learner's query probability c_a·σ_h + γ_c "
                                          "instead of γ", action="store_true")
    teacher_model: tuple[Any, ...] = option(
        (), f"human-like errors on top of the oracle: KEY=VALUE,... with keys {', '.join(MODEL_KEYS)} (e.g. "
            f"delay=0.3,jitter=0.1,lapse=0.1), or 'human' for {HUMAN} (see docs/teachers.md)", type=_models,
        metavar="SPEC")
    credit: str | None = option(None, "credit assignment: apply a correction to the state the teacher reacted to, "
                                      "--credit-delay earlier (default: on when a person teaches: keyboard, "
                                      "terminal, gamepad or mixed; off for the oracle, as in the paper's studies)",
                                choices=("on", "off"))
    credit_delay: float | str | None = option(
        None, "the reaction delay credit assignment assumes, in seconds, or auto: the learner estimates it from the "
              "session, from how soon the corrections of each episode begin (default: auto; 0.3 for COACH, which "
              "cannot estimate it; a --teacher-model delay is never told to the learner); implies --credit on "
              "unless --credit off",
        type=_seconds_or_auto, metavar="SECONDS|auto")

    def check(self) -> None:
        """The teacher models err on top of an oracle: a person alone has none."""
        kind = TEACHERS.get(self.teacher)
        if kind is None:
            raise CLIError(f"--teacher must be one of {', '.join(TEACHERS)}, got {self.teacher!r}")
        if self.teacher_model and not kind.oracle:
            raise CLIError(f"--teacher-model simulates a person's errors on the oracle; use it with --teacher oracle "
                           f"or mixed, not {self.teacher}")
        if self.credit_delay == "auto" and self.credit == "off":
            raise CLIError("--credit-delay auto estimates the teacher's delay for credit assignment, which --credit "
                           "off turns off: drop one")
        if self.person is not None and not (kind.person and kind.oracle):
            raise CLIError(f"--person chooses who overrides the oracle with --teacher mixed; --teacher {self.teacher} "
                           "has no one to override")
        pad = person_kind(self).keys == "pad" if kind.person else False
        if self.keys is not None and pad:
            raise CLIError(f"--keys {self.keys} is a keyboard's map, and a gamepad teaches here: give the pad's map "
                           "with --pad-map FILE")
        given = [flag for flag, value in (("--pad-map", self.pad_map), ("--pad", self.pad)) if value is not None]
        if given and not pad:
            raise CLIError(f"{' and '.join(given)} {'are' if len(given) > 1 else 'is'} for a gamepad, and --teacher "
                           f"{self.teacher} has none: use --teacher gamepad (or --teacher mixed --person gamepad)")

    def credit_flags(self) -> list[str]:
        """The credit flags given (``--policy-in`` refuses them: a saved learner keeps its own)."""
        return [flag for flag, value in (("--credit", self.credit), ("--credit-delay", self.credit_delay))
                if value is not None]


@dataclass(frozen=True)
class ViewOptions(OptionGroup):
    """How a session is watched: the viewer, its addresses and what the dashboard draws how often."""

    title: ClassVar[str] = "watching"

    viewer: str | None = option(None, "spawn the native Rerun viewer, serve the web viewer (on after the session "
                                      "until Ctrl-C), or none (default: spawn when a display is there, none "
                                      "otherwise)", choices=("spawn", "serve", "none"))
    bind: str = option("127.0.0.1", "with --viewer serve: the address the web viewer listens on (default 127.0.0.1, "
                                    "this machine only; 0.0.0.0 for every interface)", metavar="ADDR")
    port: int = option(9876, "the viewer's gRPC port, which the session streams to (default 9876)", type=_PORT)
    web_port: int = option(9090, "with --viewer serve: the web viewer's HTTP port (default 9090)", type=_PORT)
    map_size: int = option(64, "grid points per side of the maps (default 64)", type=count, constraint=Integer(4, 512),
                           message="{flag} must be from 4 to 512 grid points per side, got {value}")
    map_every: int | None = option(None, "draw the maps after every N corrections and at every episode's end "
                                         "(default 5; 1 when the session is paced)", type=count, metavar="N",
                                   constraint=OrNone(Integer(1)), message="{flag} must be at least 1, got {value}")
    memory_limit: str | None = option(None, "the viewer's memory: a size (4GiB, 512MB) or a share of this machine's "
                                            "(25%%); at it the viewer drops the oldest data it holds (default 25%% of "
                                            "the memory this process may use)", type=_memory_limit, metavar="SIZE")
    frame_hz: float | None = option(None, "frames per second of the session's own clock, paced or not (default 5; "
                                          "every frame when a person teaches; 0: every frame)", type=float,
                                    constraint=OrNone(Real(0.0, None)),
                                    message="{flag} must be a number ≥ 0 (0: every frame), got {value}")


@dataclass(frozen=True)
class OutputOptions(OptionGroup):
    """What a session writes: the policy (checkpointed) and the recording."""

    title: ClassVar[str] = "outputs"

    policy_out: Path | None = option(None, "save the learner here, after every episode and at the end (refused if "
                                           "it exists, unless it is the --policy-in file or --overwrite is given)",
                                     type=Path, metavar="PATH.npz")
    overwrite: bool = option(False, "replace an existing --policy-out or --save file instead of refusing",
                             action="store_true")
    checkpoint_seconds: float = option(60.0, "with --policy-out, also save within an episode when the last save is "
                                             "older than S seconds (default 60; inf: at episode ends only)",
                                       type=float, metavar="S", constraint=Duration(),
                                       message="{flag} must be a number > 0 (inf: at episode ends only), got {value}")
    save: Path | None = option(None, "the recording to write (default: recordings/<env>-<learner>-<teacher>-"
                                     "<time>.rrd)", type=Path, metavar="PATH.rrd")
    no_record: bool = option(False, "write no recording", action="store_true")

    def check(self) -> None:
        """``--save`` and ``--no-record`` exclude each other."""
        if self.no_record and self.save is not None:
            raise CLIError(f"--save {self.save} and --no-record contradict each other: drop one")
