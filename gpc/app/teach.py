"""``gpc teach``: a teaching session with its teacher, its observers and its outputs.

The command reads its option groups once (``TeachOptions``), then opens what the session needs under one
``contextlib.ExitStack`` (the env, the viewer, the outputs' locks, the teacher), teaches, and reports; whatever
happens, each closes in reverse order. Its errors are ``CLIError``s, which ``main`` turns into one line and an
exit code.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpc.app.common import (
    EXIT_INTERRUPTED,
    CLIError,
    StopFlag,
    WriteFailed,
    has_display,
    learner_for,
    plural,
    resolve_env,
)
from gpc.app.options import LearnerOptions, OutputOptions, SessionOptions, TeacherOptions, ViewOptions
from gpc.app.outputs import (
    Checkpoints,
    OutputLock,
    Outputs,
    ignore_file_size_signal,
    policy_bytes_bound,
    same_file,
)
from gpc.app.progress import ProgressBar, summary_table
from gpc.app.registry import (
    FIXED_CREDIT_DELAY,
    Teaching,
    credit_overrides,
    credit_seconds,
    describe_controls,
    describe_teacher,
    session_clock,
    session_pace,
)
from gpc.app.watch import KeepOpen, abandon, dashboard_for, open_viewer, viewer_hint
from gpc.loop import History, evaluate, teach

__all__ = ["RECORDING_ROOM", "TeachOptions", "add_teach", "cmd_teach", "session_learner", "session_teacher",
           "settings_help"]


@dataclass(frozen=True)
class TeachOptions:
    """Every option of ``gpc teach``, in its groups."""

    session: SessionOptions
    learner: LearnerOptions
    teacher: TeacherOptions
    view: ViewOptions
    output: OutputOptions

    GROUPS = (SessionOptions, LearnerOptions, TeacherOptions, ViewOptions, OutputOptions)

    @classmethod
    def add_to(cls, parser: argparse.ArgumentParser) -> None:
        """Add every group's flags."""
        for group in cls.GROUPS:
            group.add_to(parser)

    @classmethod
    def from_args(cls, namespace: argparse.Namespace) -> TeachOptions:
        """Read every group from the parsed command line (a ``CLIError`` for a value its constraint refuses)."""
        return cls(*(group.from_args(namespace) for group in cls.GROUPS))


def add_teach(sub: Any) -> None:
    """The ``teach`` subcommand's arguments."""
    parser = sub.add_parser("teach", help="run a teaching session", description="Run a teaching session.",
                            epilog="Learner settings for --set, with their meaning and each preset's value: "
                                   "`gpc teach --help-settings`. Outputs are checked before the first step; with "
                                   "--policy-out the policy is saved after every episode; `gpc replay` rebuilds "
                                   "it from the recording.")
    parser.add_argument("--help-settings", action=_SettingsHelp, nargs=0,
                        help="list the learner settings (--set KEY=VALUE): meaning, accepted values, presets")
    TeachOptions.add_to(parser)


class _SettingsHelp(argparse.Action):
    """``--help-settings``: every learner setting with its meaning, what it accepts and the presets' values."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        print(settings_help())
        parser.exit(0)


def settings_help() -> str:
    """The text of ``gpc teach --help-settings`` (from ``gpc.settings.describe`` and ``gpc.presets``)."""
    import textwrap

    from gpc.envs import ENVS
    from gpc.presets import preset
    from gpc.registry import LEARNERS
    from gpc.settings import describe

    lines = []
    for name in ("gpc", "coach"):
        entry = LEARNERS[name]
        configs = {env: preset(env, name) for env in ENVS}
        configs = {env: c for env, c in configs.items() if c is not None}
        lines.append(f"{entry.name} ({entry.description}), --set KEY=VALUE; values: default"
                     + "".join(f" | {env}" for env in configs) + "\n")
        default = entry.config_type()
        for key, value, accepts, doc in describe(default):
            values = [value] + [getattr(c, key) for c in configs.values()]
            lines.append(f"  {key} = " + " | ".join(_short(v) for v in values))
            lines.extend(textwrap.wrap(f"{doc} ({accepts})", 100, initial_indent="      ",
                                       subsequent_indent="      "))
        lines.append("")
    lines.append("gpc-ns takes the GPC settings (with scaling = normalized). Values are those of the tuned presets "
                 "(--preset tuned, the default); a COACH grid without a preset is sized from the environment.")
    return "\n".join(lines)


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return "[" + ", ".join(_short(v) for v in value) + "]"  # as --set takes it
    if value is None:
        return "null"
    return str(value).lower() if isinstance(value, bool) else str(value)


def _recording_path(save: Path | None, spec: Any, learner: Any, teacher: str) -> tuple[Path, bool]:
    """--save, or a new name under recordings/ claimed by creating it empty: (the path, whether it was claimed)."""
    if save is not None:
        if save.suffix != ".rrd":
            raise CLIError(f"--save expects a path ending in .rrd, got {save}")
        return save, False
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = f"{spec.name.replace('/', '_')}-{learner.name}-{teacher}-{stamp}"
    folder = Path("recordings")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"cannot create the folder {folder} for the recording: {exc.strerror or exc}; "
                       "name another with --save PATH.rrd") from exc
    n = 1
    while True:  # two sessions started within one second: the name is claimed by creating the file, atomically
        path = folder / (f"{base}.rrd" if n == 1 else f"{base}-{n}.rrd")
        n += 1
        if OutputLock.lock_path(path).exists():
            continue
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
        except FileExistsError:
            continue
        except OSError as exc:
            raise CLIError(f"cannot write the recording {path}: {exc.strerror or exc}; "
                           "name another with --save PATH.rrd") from exc
        return path, True


def _unclaim(recording: Path) -> None:
    """Remove the empty file that claimed a default recording name, if nothing was recorded in it."""
    if recording.exists() and recording.stat().st_size == 0:
        recording.unlink(missing_ok=True)


def _lock_outputs(files: contextlib.ExitStack, output: OutputOptions, session: SessionOptions, policy_in: Path | None,
                  learner: Any, recording: Path | None, env: Any, claimed: bool = False) -> None:
    """Every output checked before the first step, and locked until ``files`` closes (``gpc.app.outputs``).

    One that cannot be written is one line and exit code 2, before anyone has taught anything. The recording is
    written in place by the dashboard worker, so the file itself is locked too (a hard link to it is found).
    """
    policy_out = output.policy_out
    if policy_out is not None and policy_out.suffix != ".npz":
        raise CLIError(f"--policy-out expects a path ending in .npz, got {policy_out}")
    if policy_out is not None and recording is not None and (
            policy_out.resolve() == recording.resolve() or same_file(policy_out, recording)):
        raise CLIError("--policy-out and --save name the same file")
    outputs = files.enter_context(Outputs())
    if policy_out is not None:
        limit = getattr(getattr(env, "spec", None), "max_episode_steps", None) or 1000
        steps = session.total_steps or session.episodes * (session.max_steps or limit)
        outputs.file(policy_out, "the policy", overwrite=output.overwrite, flag="--policy-out",
                     need_bytes=policy_bytes_bound(learner, steps), replaces_own=same_file(policy_out, policy_in))
    if recording is not None:
        # The empty file that claimed a default name is the session's own.
        outputs.file(recording, "the recording", overwrite=output.overwrite, flag="--save", need_bytes=RECORDING_ROOM,
                     replaces_own=claimed, in_place=True)


RECORDING_ROOM = 50_000_000
"""Room a recording may need: a short session writes a few MB, a long one with every frame tens of MB."""


def _compile_notice(learner: Any, quiet: bool) -> None:
    """Build the GP's compiled kernels before the first step, saying so when they are not cached yet."""
    if not learner.has_gp_maps:
        return
    from gpc import _linalg
    from gpc.agent import GPC

    cache = Path(os.environ.get("NUMBA_CACHE_DIR") or Path(_linalg.__file__).parent / "__pycache__")
    cached = any(cache.rglob("_linalg.*.nbi")) if cache.is_dir() else False
    if not cached and not quiet:
        print("gpc: compiling the GP's numerical kernels (first run only)…", file=sys.stderr)
    # A throw-away learner with tiny budgets takes every path (add, replace, predict) once.
    config = learner.config.replace(max_policy_points=2, max_human_points=2, credit_delay=0)
    scratch = GPC(config, learner.observation_dim, learner.action_low, learner.action_high)
    rng = np.random.default_rng(0)
    for _ in range(4):
        s = rng.uniform(-1, 1, learner.observation_dim)
        scratch.correct(s, scratch.act(s).action, np.ones(learner.action_dim, dtype=int))


@dataclass
class _Session:
    """What a teaching session opened, for the loop and the report."""

    spec: Any
    env: Any
    learner: Any
    teaching: Teaching
    teacher: Any
    fps: float | None
    checkpoints: Checkpoints
    files: contextlib.ExitStack
    settings: dict
    recording: Path | None = None
    dashboard: Any = None
    viewer: str = "none"
    process: Any = None
    observers: list = field(default_factory=list)


@dataclass
class _Outcome:
    """What the loop left: the history, the final save, and how the session ended."""

    history: History
    policy: Path | None
    save_failure: str
    stop: StopFlag
    recording_problem: str = ""


def cmd_teach(args: argparse.Namespace) -> int:
    """``gpc teach``: read the options, open the session under one ExitStack, teach, report."""
    options = TeachOptions.from_args(args)
    ignore_file_size_signal()
    with contextlib.ExitStack() as stack:
        session = _open(options, stack)
        outcome = _teach(session, options, stack.enter_context(StopFlag()))
        _report(session, outcome, options)
        if outcome.save_failure:
            raise WriteFailed(outcome.save_failure)
        stop = outcome.stop
        if outcome.recording_problem and stop.signal is None:  # the worker could not write it (a full disk)
            raise WriteFailed(f"the recording is not whole: {outcome.recording_problem}")
        if session.process is not None and session.viewer == "serve" and stop.signal is None \
                and session.process.alive():
            _serve_until_interrupted(session.process)
        # Escape (the person ending the session) is a normal end; a signal is an interruption.
        return EXIT_INTERRUPTED if stop.signal is not None else 0


def _open(options: TeachOptions, stack: contextlib.ExitStack) -> _Session:
    """Everything the session needs, each closed by ``stack``.

    The env, the learner, the outputs (checked and locked), the teacher, the viewer and the dashboard.
    """
    o = options
    spec, env = resolve_env(o.session.env)
    stack.callback(env.close)
    teaching = Teaching.choose(o.teacher)
    fps = session_pace(o.teacher.teacher, o.session.fps, spec.name, env)
    learner = session_learner(o, env, spec)
    files = stack.enter_context(contextlib.ExitStack())  # the outputs' locks: released once the files are complete
    recording, claimed = (None, False) if o.output.no_record else _recording_path(o.output.save, spec, learner,
                                                                                  o.teacher.teacher)
    if claimed:
        files.callback(_unclaim, recording)
    _lock_outputs(files, o.output, o.session, o.learner.policy_in, learner, recording, env, claimed)
    clock = session_clock(o.teacher.teacher, o.session.fps, spec.name, env)
    teacher = teaching.build(env, spec, o.session.seed, clock)
    stack.callback(teacher.close)
    session = _Session(spec, env, learner, teaching, teacher, fps,
                       Checkpoints(learner, o.output.policy_out, seconds=o.output.checkpoint_seconds), files,
                       {**_session_settings(o, spec, learner, teaching, teacher), "steps_per_second": clock},
                       recording)
    session.observers = [session.checkpoints] + ([] if o.session.quiet else [ProgressBar()])
    _watch(session, o, stack)
    return session


def session_learner(options: TeachOptions, env: Any, spec: Any) -> Any:
    """The session's learner: the saved one of ``--policy-in``, or a new one from its options.

    A new learner gets the credit assignment its teacher asks for, at the session's clock.
    """
    o = options
    clock = session_clock(o.teacher.teacher, o.session.fps, spec.name, env)
    learner = learner_for(o.learner, env, spec, credit=lambda config: credit_overrides(o.teacher, config, clock),
                          credit_flags=o.teacher.credit_flags())
    if o.teacher.active_learning and not learner.has_gp_maps:
        raise CLIError("--active-learning asks with the human model's uncertainty, which COACH does not have: "
                       "use --learner gpc or gpc-ns")
    return learner


def session_teacher(options: TeachOptions, env: Any, spec: Any) -> Any:
    """The session's teacher, as its kind builds it (a person's keys from the terminal where there is no display)."""
    o = options
    clock = session_clock(o.teacher.teacher, o.session.fps, spec.name, env)
    return Teaching.choose(o.teacher).build(env, spec, o.session.seed, clock)


def _watch(session: _Session, options: TeachOptions, stack: contextlib.ExitStack) -> None:
    """The viewer, the keys for a person and the dashboard; then the session's first line."""
    o, kind = options, session.teaching.kind
    heading, keys_text = describe_controls(session.teacher, session.fps) if kind.person else ("", "")
    session.viewer, session.process = open_viewer(o.view, "spawn" if has_display() else "none", stack)
    if kind.person:
        print(f"{heading}:\n{keys_text}", file=sys.stderr)
    _compile_notice(session.learner, o.session.quiet)
    if session.recording is not None or session.viewer != "none":
        session.dashboard = dashboard_for(
            session.spec, session.env, session.recording, session.viewer, session.process, o.view,
            person=kind.person, paced=session.fps is not None, label=kind.label, keys_text=keys_text,
            session=session.settings,
            # Active learning with a person: the frame says when the learner asks for feedback (the paper's
            # open question is whether people answer such asks).
            cue_threshold=0.5 if kind.person and o.teacher.active_learning else None)
        session.observers.append(KeepOpen(session.dashboard))
    if not o.session.quiet:
        how = (f"continuing {o.learner.policy_in}" if o.learner.policy_in is not None
               else f"preset {o.learner.preset or 'tuned'}")
        print(f"teaching {session.spec.name} ({session.spec.gym_id}) with {session.learner.name} ({how}), "
              f"{describe_teacher(session.settings)}, {o.session.length()}, seed "
              f"{o.session.seed}", file=sys.stderr)
    if session.process is not None and session.process.url:
        print(f"the web viewer is at {session.process.url}", file=sys.stderr)


def _teach(session: _Session, options: TeachOptions, stop: StopFlag) -> _Outcome:
    """The loop, and its end whatever ends it.

    Signals are held, the teacher closed, the policy saved, the dashboard closed and the outputs released.
    """
    s = session
    counted = True
    try:
        history = teach(s.env, s.learner, s.teacher, options.session.episodes, seed=options.session.seed,
                        observers=s.observers, stop=stop, max_steps=options.session.max_steps, fps=s.fps,
                        total_steps=options.session.total_steps)
    except KeyboardInterrupt:  # a second Ctrl-C: the loop stopped at once; save what there is
        history = s.checkpoints.history or History()
        history.interrupted = True
        counted = False
    finally:
        stop.hold()  # from here on a signal never cuts the save or the summary short
        s.teacher.close()
        path, failure = _final_save(s, options.output.policy_out)
        _close_dashboard(s.dashboard, stop)
        s.files.close()  # the outputs are complete: another session may write them now
    problem = recording_problem(s.recording, history, counted) if s.dashboard is not None else ""
    return _Outcome(history, path, failure, stop, problem)


def _final_save(session: _Session, policy_out: Path | None) -> tuple[Path | None, str]:
    """The final save of ``--policy-out``: the path, or the failure in words (with the way to rebuild it)."""
    if policy_out is None:
        return None, ""
    path = session.checkpoints.save(final=True)
    if path is not None:
        print(f"policy saved to {path}", file=sys.stderr)
        return path, ""
    rebuild = (f"; rebuild it from the recording with `gpc replay {session.recording} --policy-out OTHER.npz`"
               if session.recording is not None else "")
    return None, f"could not save the policy to {policy_out}: {session.checkpoints.failure()}{rebuild}"


def _close_dashboard(dashboard: Any, stop: StopFlag) -> None:
    """Wait for the dashboard worker to write the rest and close the recording.

    The first signal while waiting is a note (the recording is the session's log: cutting it loses steps); a
    second abandons the wait, and the recording keeps what it had written.
    """
    if dashboard is None:
        return
    signals = 0
    while True:
        try:
            with stop.interruptible():
                dashboard.close()
            break
        except KeyboardInterrupt:
            signals += 1
            if signals == 1:
                print("gpc: finishing the recording (it is the session's log); a second Ctrl-C stops waiting and "
                      "keeps what it has written", file=sys.stderr)
                continue
            abandon(dashboard)
            print("gpc: not waiting for the dashboard: the recording keeps what it has written (`gpc replay` reads "
                  "it; repair it with `rerun rrd optimize` if `gpc inspect` says so)", file=sys.stderr)
            break
    if dashboard.worker_exitcode:
        print(f"gpc: warning: the dashboard worker failed (exit code {dashboard.worker_exitcode}); the session and "
              "its policy are not affected", file=sys.stderr)


def recording_problem(recording: Path | None, history: History, counted: bool = True) -> str:
    """"" when the session's recording is whole (``viz.inspect.verify_recording``), else what is wrong with it.

    ``counted``: the history counts exactly the steps the dashboard was sent (not so when a second Ctrl-C cut
    the loop inside a step); the recording must then hold every one.
    """
    if recording is None:
        return ""
    from viz.inspect import verify_recording

    problem = verify_recording(recording, sum(e.steps for e in history.episodes) if counted else None)
    if problem:
        # Rerun's file writer says only that it stopped ("shut down prematurely"); a full disk is the usual cause.
        try:
            stats = os.statvfs(recording.parent)
            free = stats.f_bavail * stats.f_frsize
        except OSError:
            free = None
        if free is not None and free < RECORDING_FULL_BYTES:
            problem += f" (the disk it is on is full: {free // 1024} KiB free; free some space or choose another disk)"
    return problem


RECORDING_FULL_BYTES = 1 << 20
"""Free bytes below which a recording that stopped short is put down to a full disk."""


def _report(session: _Session, outcome: _Outcome, options: TeachOptions) -> None:
    """Where the recording is, the evaluation, the summary (or ``--json``) and the notes on how it went."""
    s, history = session, outcome.history
    if s.dashboard is not None and s.recording is not None:
        if not outcome.recording_problem:
            print(f"recording saved to {s.recording}: open it with `{viewer_hint(s.recording)}`, summarise it with "
                  f"`gpc inspect {s.recording}`", file=sys.stderr)
        else:
            print(f"gpc: warning: the recording is not whole: {outcome.recording_problem}; `gpc replay` reads "
                  "what reached it", file=sys.stderr)
    eval_returns = None
    if options.session.eval_episodes and not history.interrupted:
        eval_returns = evaluate(s.env, s.learner, options.session.eval_episodes)
    late = sum(e.late_steps for e in history.episodes)
    estimate = _delay_estimate(s.learner, session_clock(options.teacher.teacher, s.fps, s.spec.name, s.env))
    if options.session.json:
        print(json.dumps({**_session_json(history, eval_returns, late, s.fps,
                                          s.recording if s.dashboard is not None else None,
                                          options.output.policy_out and outcome.policy,
                                          {**s.settings, **s.teaching.outcome(s.teacher)}),
                          "budget_spent": history.budget_spent, "credit_delay_estimate": estimate}))
        print(summary_table(history, eval_returns), file=sys.stderr)
    else:
        print(summary_table(history, eval_returns))
    if s.teaching.kind.person and s.teaching.kind.oracle:
        by = [sum(src == who for c in history.corrections for src in c.sources) for who in ("person", "oracle")]
        print(f"corrections: {plural(by[0], 'correction')} by you, {by[1]} by the oracle", file=sys.stderr)
    if estimate is not None:
        print(f"the learner estimates the teacher's reaction delay at {estimate['seconds']:.2f} s "
              f"({plural(int(estimate['steps']), 'step')}, from the first corrections of "
              f"{plural(estimate['episodes'], 'episode')})", file=sys.stderr)
    _warn_active_learning(options.teacher, history)
    if s.fps and late:
        print(f"gpc: {plural(late, 'step')} fell more than a frame behind {s.fps:g} steps/s and were not made up "
              "(try a lower --fps or a smaller --map-size)", file=sys.stderr)


def _delay_estimate(learner: Any, clock: float) -> dict | None:
    """What the learner believes the teacher's delay is (with ``--credit-delay auto``), or None."""
    found = getattr(learner, "delay_estimate", None)
    if found is None:
        return None
    return {"steps": found.steps, "seconds": found.steps / clock, "spread_steps": found.spread,
            "episodes": found.episodes}


def _warn_active_learning(teacher: TeacherOptions, history: History) -> None:
    """Active learning replaces γ with the query probability: say so when it asked far more often than γ."""
    steps = sum(e.steps for e in history.episodes)
    if not teacher.active_learning or not steps:
        return
    rate = sum(e.feedback_steps for e in history.episodes) / steps
    if rate > 2 * teacher.feedback_rate and rate > 0.02:
        print(f"gpc: note: with --active-learning the oracle corrected {rate:.2f} of the steps, far more than "
              f"γ = {teacher.feedback_rate:g}: it asks with c_a·σ_h + γ_c instead of γ (--set query_gain=... lowers "
              "it)",
              file=sys.stderr)


def _serve_until_interrupted(viewer: Any) -> None:
    """Keep the web viewer serving the finished session until Ctrl-C (or SIGTERM)."""

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    # Both installed here: a gpc started in the background of a script inherits SIGINT ignored, and the session's
    # handlers, restored by now, would give it back.
    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        # Said once the signals are in place: a Ctrl-C right after the message lands in this try.
        print(f"the session is over; the web viewer goes on serving it at {viewer.url} — press Ctrl-C to stop",
              file=sys.stderr, flush=True)
        viewer.wait()
    except KeyboardInterrupt:
        pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _session_settings(options: TeachOptions, spec: Any, learner: Any, teaching: Teaching,
                      teacher: Any = None) -> dict:
    """What the session was, as the command line made it.

    Env, learner, its preset (or the policy it continues) and the settings changed with ``--set``, the teacher
    as it behaved (the oracle's options, a teacher model, where a person's keys came from, the gamepad of the
    ``teacher`` built, credit assignment and its delay), the seed and the version of gpc. The learner's resolved
    settings are in the recording's header beside it.
    """
    import gpc

    policy_in = options.learner.policy_in
    behaviour = teaching.session(teacher)
    out = {"env": spec.name, "learner": learner.name,
           "preset": None if policy_in is not None else str(options.learner.preset or "tuned"),
           "policy_in": None if policy_in is None else str(policy_in),
           "set": dict(options.learner.settings), "teacher": behaviour.pop("teacher"), "seed": options.session.seed,
           "gpc_version": gpc.__version__, **behaviour}
    credit_delay = getattr(learner.config, "credit_delay", None)
    if getattr(learner.config, "credit_auto", False):
        out["credit"] = "auto"
    elif credit_delay is not None:
        out["credit_delay_steps"] = int(credit_delay)
        seconds = credit_seconds(options.teacher) if policy_in is None else None
        if seconds == "auto":  # the default, for a learner that cannot estimate it (credit_overrides)
            seconds = FIXED_CREDIT_DELAY
        if credit_delay and seconds is not None:
            out["credit_delay_seconds"] = seconds
    return out


def _session_json(history: Any, eval_returns: Any, late: int, fps: float | None, recording: Path | None,
                  policy: Path | None, settings: dict | None = None) -> dict:
    """``gpc teach --json``: the session's results for machines (``settings``: ``_session_settings``)."""
    intervals = np.asarray(history.step_intervals, dtype=np.float64) * 1e3
    paced = {}
    if fps is not None and intervals.size:
        paced = {"step_interval_ms": {"p50": float(np.percentile(intervals, 50)),
                                      "p99": float(np.percentile(intervals, 99)), "max": float(intervals.max()),
                                      "over_30": int(np.sum(intervals > 30.0))},
                 # How late each env.step came after its period's deadline (Alg. 2 acts before it learns).
                 "action_lateness_ms": history.action_lateness_ms}
    return {
        **(settings or {}),
        "episodes": len(history.episodes),
        "interrupted": history.interrupted,
        "returns": [e.ret for e in history.episodes],
        "steps": int(sum(e.steps for e in history.episodes)),
        "corrections": int(sum(int(e.corrections.sum()) for e in history.episodes)),
        "dictionary_size": history.episodes[-1].dictionary_size if history.episodes else 0,
        "eval_returns": None if eval_returns is None else [float(r) for r in eval_returns],
        "fps": fps,
        "late_steps": late,
        **paced,
        "recording": None if recording is None else str(recording),
        "policy": None if policy is None else str(policy),
    }

