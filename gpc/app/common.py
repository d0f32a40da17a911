"""What the commands share: argument types, errors, exit codes, signals, the env and the learner.

The teachers are built by their kinds (``gpc.app.registry``), from typed options (``gpc.app.options``).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from gpc.envs import EnvSpec, UnknownEnvironment, UnsupportedEnvironment, make_env, resolve
from gpc.learner import PolicyFileError
from gpc.presets import VARIANTS
from gpc.protocols import Learner
from gpc.registry import LEARNERS, load_learner, make_learner
from gpc.settings import parse_setting

if TYPE_CHECKING:
    from gpc.app.options import LearnerOptions

__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_USAGE",
    "EXIT_WRITE_FAILED",
    "CLIError",
    "StopFlag",
    "WriteFailed",
    "count",
    "has_display",
    "learner_for",
    "plural",
    "short_value",
    "positive",
    "preset_learner",
    "probability",
    "ranged",
    "resolve_env",
    "setting_pair",
    "terminal_is_there",
]

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_WRITE_FAILED = 2
"""The exit code when an output could not be written part-way (a full disk): 2, as for every other fault."""


class CLIError(Exception):
    """A problem with the user's input: printed as one line by ``main``, which exits with ``exit_code`` (2)."""

    exit_code = EXIT_USAGE


class WriteFailed(CLIError):
    """An output that could not be written part-way (a full disk, the file-size limit): one line naming the file."""

    exit_code = EXIT_WRITE_FAILED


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


def learner_for(options: LearnerOptions, env: Any, spec: EnvSpec,
                credit: Callable[[type], dict[str, Any]] | None = None, credit_flags: Sequence[str] = ()) -> Learner:
    """A new learner from ``--learner``, ``--preset``, ``--set`` and ``--no-alr``, or the one of ``--policy-in``.

    Args:
        options: the learner's options.
        env: the session's env.
        spec: its spec.
        credit: given the learner's config type, the credit-assignment settings the teacher asks for
            (``gpc.app.registry.credit_overrides``); ``--set`` wins over them.
        credit_flags: the credit flags given, which ``--policy-in`` refuses with the others.
    """
    if options.policy_in is not None:
        # A saved learner continues with the settings it was taught with; silently ignoring new ones would
        # make a session do something other than what its command line says.
        given = [*options.given(), *credit_flags]
        if given:
            raise CLIError(f"--policy-in continues a saved learner with its own settings; drop {', '.join(given)}")
        try:
            learner = load_learner(options.policy_in)
        except PolicyFileError as exc:
            raise CLIError(str(exc)) from exc
        if getattr(learner, "env_id", spec.name) != spec.name:
            raise CLIError(
                f"{options.policy_in} was taught on {learner.env_id!r}, not {spec.name!r}: "
                f"use `gpc teach {learner.env_id} --policy-in {options.policy_in}`"
            )
        return learner
    name = options.learner or "gpc"
    try:
        config_type = LEARNERS[name].config_type
        overrides = dict(credit(config_type)) if credit is not None else {}
        # --set comes last: an explicit setting wins over what --credit implies.
        overrides.update({key: parse_setting(config_type, key, raw) for key, raw in options.settings})
        if options.no_alr:
            overrides["adaptive_rate"] = False
    except (ValueError, TypeError) as exc:
        raise CLIError(str(exc)) from exc
    return preset_learner(name, env, spec, options.preset, overrides)


def preset_learner(name: str, env: Any, spec: EnvSpec, preset: str | None, overrides: dict[str, Any]) -> Learner:
    """A new ``name`` learner from a preset, with ``overrides`` on top; a ``CLIError`` in one line if it cannot be.

    ``preset`` is a built-in one ("tuned", the default, or "paper") or a preset file (TOML, as ``gpc tune``
    writes it), which must have settings for this env and learner if it has any.
    """
    variant = preset or "tuned"
    try:
        if variant not in VARIANTS:  # a preset file: its settings, then the overrides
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


def short_value(value: object) -> str:
    """A setting's value for a person to read: floats to 4 significant digits, lists as [a, b]."""
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(short_value(v) for v in value) + "]"
    return str(value)
