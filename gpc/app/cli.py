"""The ``gpc`` command: teach, evaluate, inspect, screenshot, replay, export, reproduce, study, tune and envs.

gpc teach ENV [--learner gpc|gpc-ns|coach] [--teacher oracle|keyboard|terminal|gamepad|mixed] [--episodes N] ...
gpc evaluate POLICY.npz [--episodes N] [--seed S] [--json]
gpc inspect RECORDING.rrd [--json]
gpc replay RECORDING.rrd|DATASET --policy-out POLICY.npz [--learner gpc|gpc-ns|coach]
gpc export RECORDING.rrd|FOLDER... --minari NAMESPACE/ENV/NAME-vN [--out DIR] [--overwrite]
gpc screenshot RECORDING.rrd [--out DIR]
gpc reproduce robustness|learning-rate|active-learning|teachers|all [--seeds N] ...
gpc study plan|run|report PROTOCOL.toml|DIR ...
gpc tune ENV [--learner gpc|gpc-ns|coach] [--trials N] ...
gpc envs [--json]

Every command reads its options once into typed groups (``gpc.app.options``) and raises a ``CLIError`` for bad
input; ``main`` is the one place that turns errors into a line on stderr and an exit code.
"""

from __future__ import annotations

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import gpc.app  # noqa: F401  (one BLAS thread, before numpy loads)
from gpc.app.common import EXIT_INTERRUPTED, EXIT_USAGE, CLIError, short_value  # noqa: E402
from gpc.app.evaluate import add_evaluate, cmd_evaluate  # noqa: E402
from gpc.app.teach import add_teach, cmd_teach  # noqa: E402
from gpc.envs import ENVS, make_env, person_pace  # noqa: E402
from gpc.presets import preset  # noqa: E402

__all__ = ["build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line and exit code 2, as for every other bad input
        self.exit(EXIT_USAGE, f"gpc: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    import gpc
    from gpc.app.datasets import add_export
    from gpc.app.experiments.command import add_reproduce
    from gpc.app.recordings import add_inspect, add_screenshot
    from gpc.app.replay import add_replay
    from gpc.app.study.command import add_study
    from gpc.app.tune.command import add_tune

    parser = _Parser(prog="gpc", description="Gaussian Process Coach: teach a controller with corrections.")
    parser.add_argument("--version", action="version", version=f"gpc {gpc.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    add_teach(sub)
    add_evaluate(sub)
    add_reproduce(sub)
    add_screenshot(sub)
    add_inspect(sub)
    add_replay(sub)
    add_export(sub)
    add_study(sub)
    add_tune(sub)
    envs = sub.add_parser("envs", help="list the environments, presets and reference controllers",
                          description="List the benchmark environments: what each task is, its states and actions, "
                                      "the GPC preset, the reference controller's return (what the oracle "
                                      "teaches towards) and the slice the maps are drawn over. Any other "
                                      "gymnasium id with a Box action space can be taught by a person.")
    envs.add_argument("--json", action="store_true", help="print the list as JSON")
    return parser


def cmd_envs(args: argparse.Namespace) -> int:
    """``gpc envs``: the tasks, their presets and references; ``--json`` keeps every number in full."""
    rows = []
    for spec in ENVS.values():
        env = make_env(spec)
        cfg = preset(spec.name, "gpc")
        rows.append({
            "name": spec.name, "gym_id": spec.gym_id, "description": spec.description,
            "states": int(np.prod(env.observation_space.shape)), "actions": int(env.action_space.shape[0]),
            "reference": spec.reference_return, "person_pace": person_pace(spec.name),
            "preset_gpc": {k: getattr(cfg, k) for k in (
                "policy_variance", "policy_lengthscale", "policy_nu", "human_variance", "human_lengthscale",
                "constant_rate", "policy_weights")},
            "map": [spec.view_labels[i] for i in spec.slice_dims] if spec.view_labels else [],
        })
        env.close()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        p = {key: short_value(value) for key, value in r["preset_gpc"].items()}
        print(f"{r['name']:12s} {r['gym_id']}: {r['description']}")
        print(f"{'':12s} {r['states']} states, {r['actions']} action(s); reference controller: {r['reference']}")
        print(f"{'':12s} gpc preset: c_p={p['policy_variance']} l_p={p['policy_lengthscale']} ν={p['policy_nu']} "
              f"c_h={p['human_variance']} l_h={p['human_lengthscale']} c_r={p['constant_rate']} "
              f"weights={p['policy_weights']}")
        print(f"{'':12s} a person teaches at {r['person_pace']:g} steps/s; maps over: {' × '.join(r['map'])}\n")
    print("Any other gymnasium id with a Box action space works too, taught by a person (--teacher keyboard or "
          "terminal; the oracle needs a reference controller), best with --learner gpc-ns (it needs no weights).")
    return 0


# Commands that need Rerun's readers or the studies load them only when they run: (module, function).
_LATER = {
    "inspect": ("gpc.app.recordings", "cmd_inspect"),
    "screenshot": ("gpc.app.recordings", "cmd_screenshot"),
    "replay": ("gpc.app.replay", "cmd_replay"),
    "export": ("gpc.app.datasets", "cmd_export"),
    "reproduce": ("gpc.app.experiments.command", "cmd_reproduce"),
    "tune": ("gpc.app.tune.command", "cmd_tune"),
    "study": ("gpc.app.study.command", "cmd_study"),
}


def _command(name: str) -> Callable[[argparse.Namespace], int]:
    if name in _LATER:
        import importlib

        module, function = _LATER[name]
        return getattr(importlib.import_module(module), function)
    return COMMANDS[name]


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "teach": cmd_teach,
    "evaluate": cmd_evaluate,
    "envs": cmd_envs,
}


class _ClosedPipeTolerant:
    """A text stream that, once its reader has gone (``gpc teach ... 2>&1 | head``), writes to /dev/null.

    A session must not die half-way because nobody reads its progress any more: it goes on, saves its policy
    and closes its recording, as after Ctrl-C.
    """

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._to_null()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._to_null()

    def _to_null(self) -> None:
        # The descriptor itself goes to /dev/null, so that the stream's own buffer (and the flush at exit)
        # finds a reader.
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, self._stream.fileno())
        finally:
            os.close(null)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gpc`` console script."""
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _ClosedPipeTolerant(sys.stdout), _ClosedPipeTolerant(sys.stderr)
    previous = _terminate_as_interrupt()
    from gpc.app.outputs import ignore_file_size_signal

    ignore_file_size_signal()  # a write past `ulimit -f` is then an OSError (EFBIG) with a line, not a silent kill
    try:
        args = build_parser().parse_args(argv)
        return _command(args.command)(args)
    except CLIError as exc:  # bad input, or an output that could not be written: one line, exit code 2
        print(f"gpc: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("gpc: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (OSError, UnicodeError) as exc:  # a file no command's own check caught: one line naming it
        _debug()
        print(f"gpc: error: {_file_error(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # noqa: BLE001  (a bug: one line and where to report it, not a traceback)
        _debug()
        where = f" at {_where(exc)}" if _where(exc) else ""
        print(f"gpc: internal error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}{where}; "
              f"please report it {_report_to()} with the command line and what GPC_DEBUG=1 prints (the traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        sys.stdout, sys.stderr = streams
        import signal

        if previous is not None and signal.getsignal(signal.SIGTERM) is _interrupt:  # a session's SIG_IGN stays
            signal.signal(signal.SIGTERM, previous)


EXIT_INTERNAL = 70
"""The exit code of an unexpected exception (sysexits' EX_SOFTWARE): a bug, not the user's input."""


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _terminate_as_interrupt() -> Any:
    """SIGTERM before (or between) a command's sessions unwinds as Ctrl-C does: what was opened is closed, exit 130.

    A session's own handler (``StopFlag``) replaces this one while it runs. A SIGTERM its parent ignored stays
    ignored. Returns the handler to restore (None: unchanged).
    """
    import signal

    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        return signal.signal(signal.SIGTERM, _interrupt)
    return None


def _debug() -> None:
    """With ``GPC_DEBUG=1``, the traceback of the exception being handled, on stderr."""
    if os.environ.get("GPC_DEBUG", "") not in ("", "0"):
        import traceback

        traceback.print_exc()


def _report_to() -> str:
    """Where a bug is reported: the package's issue tracker (``[project.urls]``), else its maintainers."""
    from importlib import metadata

    with contextlib.suppress(metadata.PackageNotFoundError):
        for entry in metadata.metadata("gpc").get_all("Project-URL") or []:
            label, _, url = entry.partition(",")
            if label.strip().lower() in ("issues", "bug tracker", "tracker", "bugs"):
                return f"at {url.strip()}"
    return "to gpc's maintainers (the issue tracker of the repository it came from)"


def _where(exc: BaseException) -> str:
    """The innermost frame of gpc's own code the exception passed through (``gpc/app/tune/command.py:123``)."""
    import traceback

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    found = ""
    for frame in traceback.extract_tb(exc.__traceback__):
        if frame.filename.startswith(root) and "site-packages" not in frame.filename:
            found = f"{os.path.relpath(frame.filename, root)}:{frame.lineno}"
    return found


def _file_error(exc: OSError | UnicodeError) -> str:
    """An ``OSError`` or a decoding error in one line that names the file (and what to do)."""
    from gpc.app.outputs import reason

    if isinstance(exc, OSError):
        names = [n for n in (exc.filename, exc.filename2) if n]
        where = " → ".join(str(n) for n in names) or _file_in(exc) or "a file"
        return f"{where}: {reason(exc)}"
    where = _file_in(exc) or "a file"
    return (f"{where} is not UTF-8 text ({type(exc).__name__} at byte {getattr(exc, 'start', '?')}): save it as "
            "UTF-8, or give another file")


def _file_in(exc: BaseException) -> str:
    """The file an exception was reading or writing, found among the locals of the frames it passed through."""
    tb, found = exc.__traceback__, ""
    while tb is not None:
        for name, value in tb.tb_frame.f_locals.items():
            if name in ("path", "file", "filename", "fh", "f", "stored", "source") or isinstance(value, os.PathLike):
                text = getattr(value, "name", value) if not isinstance(value, os.PathLike | str) else value
                if isinstance(text, os.PathLike | str) and str(text) and not str(text).startswith("<"):
                    found = str(text)
        tb = tb.tb_next
    return found


if __name__ == "__main__":
    sys.exit(main())
