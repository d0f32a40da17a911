"""What the commands share: argument types, errors, exit codes, signals, and the env, learner and teacher.

Each is built from the command line here, once for every command.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

from gpc.envs import EnvSpec, UnknownEnvironment, UnsupportedEnvironment, make_env, resolve
from gpc.learner import PolicyFileError
from gpc.presets import VARIANTS
from gpc.protocols import Learner, Teacher
from gpc.registry import LEARNERS, load_learner, make_learner
from gpc.settings import SettingError, parse_setting

__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_USAGE",
    "CLIError",
    "StopFlag",
    "count",
    "has_display",
    "learner_for",
    "oracle_for",
    "plural",
    "probability",
    "ranged",
    "resolve_env",
    "setting_pair",
    "teacher_for",
    "terminal_is_there",
]

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class CLIError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


def probability(text: str) -> float:
    """An argument in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0 or math.isnan(value):
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text}")
    return value


def ranged(kind: type, low: float, high: float, what: str) -> Any:
    """An argument type: a ``kind`` (int or float) from ``low`` to ``high``, else a message naming ``what``."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what} from {low:g} to {high:g}, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected {what} from {low:g} to {high:g}, got {value}")
        return value

    return parse


def _whole(text: str, low: int) -> int:
    """A whole number ≥ ``low``, else the argparse message that says so."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ {low}, got {value}")
    return value


def positive(text: str) -> int:
    """An argument that is a whole number ≥ 1."""
    return _whole(text, 1)


def count(text: str) -> int:
    """An argument that is a whole number ≥ 0."""
    return _whole(text, 0)


def setting_pair(text: str) -> tuple[str, str]:
    """``KEY=VALUE`` from ``--set``; the value is read by the setting's own constraint once the learner is known."""
    key, sep, raw = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. constant_rate=0.1), got {text!r}")
    return key.strip(), raw


class StopFlag:
    """SIGINT/SIGTERM end the session after the current step; a second Ctrl-C stops the loop at once.

    Once the loop is over, ``hold()`` makes every further signal a note: the final save and the summary are
    never cut short by a second Ctrl-C or SIGTERM. ``interruptible()`` makes a signal a ``KeyboardInterrupt``
    again for what may be abandoned (waiting for the dashboard to finish its recording). When a signal ended
    the session, further ones are ignored after the block: the command is on its way out with 130.
    """

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}
        self._mode = "loop"
        self._told = False

    def __call__(self) -> bool:
        """Whether a signal asked the session to stop."""
        return self.signal is not None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        first = self.signal is None
        self.signal = self.signal or signum
        if self._mode == "interruptible":
            raise KeyboardInterrupt
        if self._mode == "held":
            if not self._told:
                self._told = True
                print("\ngpc: saving: this finishes first (only SIGKILL would stop it)", file=sys.stderr)
            return
        if not first and signum == signal.SIGINT:
            self._mode = "held"  # one KeyboardInterrupt stops the loop; what follows is the save
            raise KeyboardInterrupt
        if first:
            print("\ngpc: stopping after this step (saving what there is)…", file=sys.stderr)

    def hold(self) -> None:
        """From now on a signal is only noted (the final save and the summary)."""
        self._mode = "held"

    @contextmanager
    def interruptible(self) -> Iterator[None]:
        """Within the block a signal raises ``KeyboardInterrupt``; afterwards signals are held again."""
        self._mode = "interruptible"
        try:
            yield
        finally:
            self._mode = "held"

    def __enter__(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.signal is not None:
            # The command is ending on a signal, its save done: more of them (a burst of Ctrl-C, a SIGTERM after
            # it) are ignored to the end. A Python handler would not do: the interpreter's finalisation puts back
            # the default action, and a signal arriving then ended the process with -15 instead of 130.
            for sig in self._previous:
                signal.signal(sig, signal.SIG_IGN)
            return
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def resolve_env(name: str, render_mode: str | None = None) -> tuple[EnvSpec, Any]:
    """The spec and a made env, or a ``CLIError`` naming what is wrong."""
    try:
        spec = resolve(name)
        return spec, make_env(spec, render_mode=render_mode)
    except (UnknownEnvironment, UnsupportedEnvironment) as exc:
        raise CLIError(str(exc)) from exc


def learner_for(args: argparse.Namespace, env: Any, spec: EnvSpec) -> Learner:
    """A new learner from ``--learner``, ``--preset``, ``--set``, ``--no-alr`` and ``--credit``, or ``--policy-in``.

    ``--credit`` and ``--credit-delay`` are read by ``gpc.app.teacher_options.credit_overrides``.
    """
    from gpc.app.teacher_options import credit_overrides

    if args.policy_in is not None:
        # A saved learner continues with the settings it was taught with; silently ignoring new ones would
        # make a session do something other than what its command line says.
        given = [name for name, value in (("--set", args.settings), ("--no-alr", args.no_alr),
                                          ("--preset", args.preset), ("--learner", args.learner),
                                          ("--credit", getattr(args, "credit", None)),
                                          ("--credit-delay", getattr(args, "credit_delay", None)))
                 if value is not None and value is not False and value != []]
        if given:
            raise CLIError(f"--policy-in continues a saved learner with its own settings; drop {', '.join(given)}")
        try:
            learner = load_learner(args.policy_in)
        except PolicyFileError as exc:
            raise CLIError(str(exc)) from exc
        if getattr(learner, "env_id", spec.name) != spec.name:
            raise CLIError(
                f"{args.policy_in} was taught on {learner.env_id!r}, not {spec.name!r}: "
                f"use `gpc teach {learner.env_id} --policy-in {args.policy_in}`"
            )
        return learner
    name = args.learner or "gpc"
    try:
        config_type = LEARNERS[name].config_type
        overrides = credit_overrides(args, env, config_type)
        # --set comes last: an explicit setting wins over what --credit implies.
        overrides.update({key: parse_setting(config_type, key, raw) for key, raw in args.settings})
        if args.no_alr:
            overrides["adaptive_rate"] = False
        variant = args.preset or "tuned"
        if variant not in VARIANTS:  # a preset file, as `gpc tune` writes it: its settings, then --set
            from gpc.presets import PresetFileError, load_preset_file

            try:
                found = load_preset_file(Path(variant))
            except PresetFileError as exc:
                raise CLIError(str(exc)) from exc
            if found.settings and (spec.name, name) not in found.settings:
                has = ", ".join(f"{e} {learner}" for e, learner in sorted(found.settings))
                raise CLIError(f"{variant} has settings for {has}, not for {spec.name} {name}: use a preset file for "
                               f"{spec.name} (or --preset tuned|paper)")
            overrides = {**found.overrides(spec.name, name), **overrides}
            variant = found.base
        return make_learner(name, env, variant=variant, **overrides)
    except (ValueError, TypeError) as exc:
        raise CLIError(str(exc)) from exc


def oracle_for(args: argparse.Namespace, env: Any, spec: EnvSpec) -> Teacher:
    """The oracle of ``--feedback-rate``, ``--error-rate``, ``--delta``, ``--feedback-schedule`` and AL.

    The teacher models of ``--teacher-model`` go on top (``gpc.app.teacher_options.wrap_teacher``).
    """
    from gpc.app.teacher_options import wrap_teacher
    from teachers import OracleTeacher, parse_schedule

    try:
        schedule = parse_schedule(args.feedback_schedule, args.feedback_rate)
        oracle = OracleTeacher.for_env(spec.name, env, feedback_rate=schedule, error_rate=args.error_rate,
                                       delta=args.delta, seed=args.seed, active_learning=args.active_learning)
        return wrap_teacher(oracle, args, env, seed=args.seed)
    except (ValueError, SettingError) as exc:
        raise CLIError(str(exc)) from exc


def teacher_for(args: argparse.Namespace, env: Any, spec: EnvSpec, start: Any = None) -> Teacher:
    """The teacher of ``--teacher``: the oracle, a person on the keyboard or in the terminal, or oracle and person.

    Where a person is to teach on the keyboard but there is no display and the program runs in a terminal
    (over SSH, on a console), the terminal teacher takes over with a one-line notice. ``start`` says how a
    person's episodes begin (``teachers.keyboard.EpisodeStart``; default: the first at once, the others after
    Space, so that there is a pause between episodes).
    """
    if args.teacher == "oracle":
        return oracle_for(args, env, spec)
    if args.teacher in ("keyboard", "terminal") and getattr(args, "teacher_model", None):
        raise CLIError(f"--teacher-model simulates a person's errors on the oracle; use it with --teacher oracle or "
                       f"mixed, not {args.teacher}")
    from teachers.keyboard import (
        EpisodeStart,
        KeyboardTeacher,
        KeyboardUnavailable,
        MixedTeacher,
        default_keymap,
        load_keymap,
    )
    from teachers.terminal import TerminalTeacher, TerminalUnavailable

    k = int(env.action_space.shape[0])
    terminal = args.teacher == "terminal"
    if args.teacher in ("keyboard", "mixed") and not has_display() and terminal_is_there():
        instead = "the oracle teaches, and you may override it from this terminal" if args.teacher == "mixed" \
            else "reading your keys from this terminal instead (as --teacher terminal does)"
        print(f"gpc: no X display here: {instead}", file=sys.stderr)
        terminal = True
    if start is None:
        # A first-time teacher needs a moment before the agent moves: the first episode starts as --start says
        # (a countdown by default), every later one waits for Space.
        start = EpisodeStart("paused", first=getattr(args, "start", None) or "countdown")
    try:
        keymap = load_keymap(args.keys, k) if args.keys is not None else default_keymap(spec.name, k)
        oracle = oracle_for(args, env, spec) if args.teacher == "mixed" else None
        if terminal:
            person: Any = TerminalTeacher(keymap, start=start)
        else:
            person = KeyboardTeacher(keymap, correction_hz=args.correction_hz, start=start)
    except KeyboardUnavailable as exc:
        raise CLIError(f"{exc}, or --teacher terminal to type the keys in a terminal") from exc
    except (ValueError, TerminalUnavailable) as exc:
        raise CLIError(str(exc)) from exc
    if args.teacher == "terminal" and getattr(args, "fps", None) is None:
        # A person teaches: pace the session at the env's own frame rate, as for the keyboard.
        args.fps = float(env.metadata.get("render_fps") or 30)
    return person if oracle is None else MixedTeacher(oracle, person)


def terminal_is_there() -> bool:
    """Whether a person sits at this program's terminal: its input and its messages (stderr) are a terminal."""
    try:
        return os.isatty(0) and os.isatty(2)
    except OSError:
        return False


def plural(n: int, word: str, many: str | None = None) -> str:
    """``1 step``, ``2 steps``, ``0 corrections`` (``many`` for irregular plurals)."""
    return f"{n} {word if n == 1 else (many or word + 's')}"


def has_display() -> bool:
    """Whether an X or Wayland display is there."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
