"""``gpc teach`` and ``gpc evaluate``.

A teaching session with its teacher, observers and outputs; and a saved policy run without feedback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from gpc.app.common import (
    EXIT_INTERRUPTED,
    CLIError,
    StopFlag,
    count,
    has_display,
    learner_for,
    plural,
    probability,
    ranged,
    resolve_env,
    setting_pair,
    teacher_for,
)
from gpc.app.outputs import (
    EXIT_WRITE_FAILED,
    Checkpoints,
    OutputLock,
    check_output,
    ignore_file_size_signal,
    policy_bytes_bound,
    same_file,
)
from gpc.app.progress import ProgressBar, summary_table
from gpc.app.teacher_options import add_teacher_options
from gpc.learner import PolicyFileError
from gpc.loop import History, Observer, evaluate, teach
from gpc.protocols import Feedback, SessionControl
from gpc.registry import learner_names, load_learner

__all__ = ["add_evaluate", "add_teach", "cmd_evaluate", "cmd_teach", "viewer_hint"]


def add_teach(sub: Any) -> None:
    """The ``teach`` subcommand's arguments."""
    parser = sub.add_parser("teach", help="run a teaching session", description="Run a teaching session.",
                            epilog="Learner settings for --set, with their meaning and each preset's value: "
                                   "`gpc teach --help-settings`. Outputs are checked before the first step; with "
                                   "--policy-out the policy is saved after every episode; `gpc replay` rebuilds "
                                   "it from the recording.")
    parser.add_argument("--help-settings", action=_SettingsHelp, nargs=0,
                        help="list the learner settings (--set KEY=VALUE): meaning, accepted values, presets")
    parser.add_argument("env", metavar="ENV",
                       help="pendulum, cartpole, lunarlander, or any gymnasium id with a Box action space")
    parser.add_argument("--learner", default=None, choices=learner_names(),
                       help="gpc (custom input scaling; the default), gpc-ns (normalized scaling) or the coach "
                            "baseline")
    parser.add_argument("--teacher", default="oracle", choices=("oracle", "keyboard", "terminal", "mixed"),
                       help="oracle: a simulated teacher that compares with a reference controller; keyboard: you, "
                            "with the arrow keys (needs an X display; without one, in a terminal, the terminal "
                            "teacher takes over); terminal: you, typing the keys in this terminal (over SSH or on "
                            "Wayland; each press one correction); mixed: the oracle teaches and you may override")
    parser.add_argument("--keys", type=Path, default=None, metavar="FILE",
                       help="a key map (TOML or JSON: key = [action dimension, +1 or -1]) instead of the default")
    parser.add_argument("--fps", type=float, default=None,
                       help="pace the session at this many steps per second (default: the env's own frame rate "
                            "when a person teaches, keyboard, terminal or mixed; unpaced, as fast as it computes, "
                            "for the oracle alone); lower it to give yourself more time")
    parser.add_argument("--correction-hz", type=float, default=10.0,
                       help="how often a held key corrects, per second (default 10)")
    parser.add_argument("--episodes", type=count, default=10, help="episodes to teach (default 10)")
    parser.add_argument("--seed", type=count, default=0,
                       help="seeds the env, the teacher and the learner (a whole number ≥ 0; default 0)")
    parser.add_argument("--feedback-rate", type=probability, default=0.05,
                       help="γ: the oracle's probability of correcting a wrong action (default 0.05, the paper's)")
    parser.add_argument("--error-rate", type=probability, default=0.0,
                       help="e: the probability that a correction points the wrong way (default 0)")
    parser.add_argument("--delta", type=probability, default=0.05,
                       help="the oracle's dead-zone as a fraction of each action's range (default 0.05)")
    parser.add_argument("--feedback-schedule", default="constant", metavar="SCHEDULE",
                       help="constant; exp:TAU for γ·exp(-TAU·episode) as in D-COACH; linear:EPISODES for a "
                            "linear decay to 0 as in PPMP (default constant)")
    parser.add_argument("--active-learning", action="store_true",
                       help="the oracle corrects with the learner's query probability c_a·σ_h + γ_c instead of γ")
    parser.add_argument("--no-alr", action="store_true",
                       help="switch the adaptive learning rate off: every correction moves the action by the "
                            "fixed rate r_c (setting fixed_rate); not to be confused with constant_rate c_r, the "
                            "floor added to σ_p + σ_h by the adaptive rate")
    parser.add_argument("--preset", default=None, metavar="tuned|paper|FILE",
                       help="tuned presets (the default), the paper's Table II values, or a preset file (TOML) as "
                            "`gpc tune` writes it")
    parser.add_argument("--set", dest="settings", type=setting_pair, action="append", default=[], metavar="KEY=VALUE",
                       help="override a learner setting, e.g. --set constant_rate=0.1 (repeatable; booleans are "
                            "true/false/1/0; --help-settings lists them)")
    parser.add_argument("--max-steps", type=count, default=None, help="cap every episode at this many steps")
    parser.add_argument("--eval-episodes", type=count, default=0,
                       help="after teaching, evaluate the policy without feedback on this many episodes "
                            "(default 0: none)")
    parser.add_argument("--policy-out", type=Path, default=None, metavar="PATH.npz",
                        help="save the learner here, after every episode and at the end (refused if it exists, "
                             "unless it is the --policy-in file or --overwrite is given)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --policy-out or --save file instead of refusing")
    parser.add_argument("--checkpoint-seconds", type=float, default=60.0, metavar="S",
                        help="with --policy-out, also save within an episode when the last save is older than S "
                             "seconds (default 60; inf: at episode ends only)")
    parser.add_argument("--policy-in", type=Path, default=None, metavar="PATH.npz",
                       help="continue teaching a saved learner")
    parser.add_argument("--save", type=Path, default=None, metavar="PATH.rrd",
                       help="the recording to write (default: recordings/<env>-<learner>-<teacher>-<time>.rrd)")
    parser.add_argument("--no-record", action="store_true", help="write no recording")
    parser.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                        help="with --viewer serve: the address the web viewer listens on (default 127.0.0.1, this "
                             "machine only; 0.0.0.0 for every interface)")
    parser.add_argument("--port", type=_PORT, default=9876,
                        help="the viewer's gRPC port, which the session streams to (default 9876)")
    parser.add_argument("--web-port", type=_PORT, default=9090,
                        help="with --viewer serve: the web viewer's HTTP port (default 9090)")
    parser.add_argument("--viewer", default=None, choices=("spawn", "serve", "none"),
                       help="spawn the native Rerun viewer, serve the web viewer (on after the session until "
                            "Ctrl-C), or none "
                            "(default: spawn when a display is there, none otherwise)")
    parser.add_argument("--map-size", type=count, default=64, help="grid points per side of the maps (default 64)")
    parser.add_argument("--map-every", type=count, default=None, metavar="N",
                       help="draw the maps after every N corrections and at every episode's end (default 5; 1 "
                            "when the session is paced)")
    parser.add_argument("--frame-hz", type=float, default=None,
                       help="frames per second of the session's own clock, paced or not (default 5; every frame "
                            "when a person teaches; 0: every frame)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    parser.add_argument("--start", default="countdown", choices=("countdown", "paused", "now"),
                        help="when a person teaches: how the first episode begins (a 3-second countdown, waiting "
                             "for Space, or at once); every later episode waits for Space (default countdown)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object with the session's results on stdout (the rest goes to stderr)")
    add_teacher_options(parser)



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


_PORT = ranged(int, 1, 65535, "a port number")


def add_evaluate(sub: Any) -> None:
    """The ``evaluate`` subcommand's arguments."""
    parser = sub.add_parser("evaluate", help="run a saved policy without feedback",
                        description="Run a saved policy without feedback and report its returns.")
    parser.add_argument("policy", type=Path, metavar="POLICY.npz")
    parser.add_argument("--episodes", type=count, default=10, help="episodes, at least 1 (default 10)")
    parser.add_argument("--seed", type=count, default=10_000, help="seed of the evaluation episodes (default 10000)")
    parser.add_argument("--env", default=None, help="the environment (default: the one the policy was taught on)")
    parser.add_argument("--json", action="store_true", help='print {"returns": [...], "mean": ..., "std": ...}')
    parser.add_argument("--save", type=Path, default=None, metavar="PATH.rrd",
                        help="record the episodes with the dashboard (the policy's maps and frames) to watch them "
                             "later (the same episodes and returns as without it)")
    parser.add_argument("--viewer", default=None, choices=("spawn", "serve", "none"),
                        help="show the episodes live: spawn the native viewer, serve the web viewer, or none "
                             "(the default)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --save file")
    parser.add_argument("--fps", type=float, default=None,
                        help="with --save or --viewer, pace the episodes at this many steps per second")
    parser.add_argument("--bind", default="127.0.0.1", metavar="ADDR", help="with --viewer serve: the address")
    parser.add_argument("--port", type=_PORT, default=9876, help="the viewer's gRPC port (default 9876)")
    parser.add_argument("--web-port", type=_PORT, default=9090, help="the web viewer's port (default 9090)")
    parser.add_argument("--map-size", type=count, default=64, help="grid points per side of the maps (default 64)")
    parser.add_argument("--map-every", type=count, default=None, metavar="N", help=argparse.SUPPRESS)
    parser.add_argument("--frame-hz", type=float, default=None,
                        help="frames per second of the recording's clock (default 5; 0: every frame)")


def _recording_path(args: argparse.Namespace, spec: object, learner: object) -> tuple[Path, bool]:
    """--save, or a new name under recordings/ claimed by creating it empty: (the path, whether it was claimed)."""
    if args.save is not None:
        if args.save.suffix != ".rrd":
            raise CLIError(f"--save expects a path ending in .rrd, got {args.save}")
        return args.save, False
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = f"{spec.name.replace('/', '_')}-{learner.name}-{args.teacher}-{stamp}"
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


def viewer_hint(path: Path) -> str:
    """The command that opens a recording where the user is: the native viewer with a display, else the web one."""
    from gpc.app.sinks import rerun_executable

    command = rerun_executable()
    if Path(command).is_absolute():
        with contextlib.suppress(ValueError):
            command = str(Path(command).relative_to(Path.cwd()))
    if has_display():
        return f"{command} {path}"
    return f"{command} --web-viewer --bind 127.0.0.1 {path}"  # this machine only, as --viewer serve


def _dashboard(spec: Any, env: Any, sinks: Any, args: argparse.Namespace, keys_text: str, person: bool,
               paced: bool, label: str | None = None, session: dict | None = None) -> Any:
    """The dashboard worker: a person watches in real time (every frame, maps as fresh as a correction)."""
    from viz.worker import BackgroundDashboard, DashboardOptions

    env_fps = float(env.metadata.get("render_fps") or 30)
    frame_hz = args.frame_hz if args.frame_hz is not None else (0.0 if person else 5.0)
    frame_every = max(1, round(env_fps / frame_hz)) if frame_hz > 0 else 1
    # Paced sessions are watched as they run: the maps follow every correction (a worker that falls behind
    # skips states); unpaced ones keep a map state after every fifth.
    map_every = args.map_every if args.map_every is not None else (1 if paced else 5)
    teacher = getattr(args, "teacher", "oracle")
    options = DashboardOptions(
        save=sinks.save, viewer=sinks.viewer, grpc_url=sinks.grpc_url, map_size=args.map_size, map_every=map_every,
        frame_every=frame_every,
        teacher_label=label or {"keyboard": "person", "mixed": "oracle (and a person)"}.get(
            teacher, "simulated teacher (oracle)"),
        keys_text=keys_text, live=paced,
        # Active learning with a person: the frame says when the learner asks for feedback (the paper's open
        # question is whether people answer such asks).
        cue_threshold=0.5 if person and getattr(args, "active_learning", False) else None,
        session=session,
    )
    return BackgroundDashboard(spec, options)


class _KeepOpen(Observer):
    """Forwards every event but the session's end: the caller closes the dashboard after the policy is saved."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def on_session_start(self, info: Any) -> None:
        """Forwarded."""
        self.inner.on_session_start(info)

    def on_episode_start(self, episode: int, state: np.ndarray) -> None:
        """Forwarded."""
        self.inner.on_episode_start(episode, state)

    def on_step(self, event: Any) -> None:
        """Forwarded."""
        self.inner.on_step(event)

    def on_episode_end(self, record: Any) -> None:
        """Forwarded."""
        self.inner.on_episode_end(record)


def _check_view_options(args: argparse.Namespace) -> None:
    if not 4 <= args.map_size <= 512:
        raise CLIError(f"--map-size must be from 4 to 512 grid points per side, got {args.map_size}")
    if args.map_every is not None and args.map_every < 1:
        raise CLIError(f"--map-every must be at least 1, got {args.map_every}")
    if args.frame_hz is not None and not (math.isfinite(args.frame_hz) and args.frame_hz >= 0):
        raise CLIError(f"--frame-hz must be a number ≥ 0 (0: every frame), got {args.frame_hz}")


def _check_outputs(args: argparse.Namespace, learner: Any, recording: Path | None, env: Any,
                   claimed: bool = False) -> OutputLock:
    """Every output checked (and locked) before the first step: one line and exit 2 if one cannot be written."""
    policy_out = getattr(args, "policy_out", None)
    if policy_out is not None and policy_out.suffix != ".npz":
        raise CLIError(f"--policy-out expects a path ending in .npz, got {policy_out}")
    if policy_out is not None and recording is not None and policy_out.resolve() == recording.resolve():
        raise CLIError("--policy-out and --save name the same file")
    lock = OutputLock([policy_out, recording]).acquire()
    try:
        if policy_out is not None:
            limit = getattr(getattr(env, "spec", None), "max_episode_steps", None) or 1000
            steps = args.episodes * (args.max_steps or limit)
            check_output(policy_out, "the policy", overwrite=args.overwrite, flag="--policy-out",
                         need_bytes=policy_bytes_bound(learner, steps),
                         replaces_own=same_file(policy_out, getattr(args, "policy_in", None)))
        if recording is not None:
            check_output(recording, "the recording", overwrite=args.overwrite, flag="--save",
                         need_bytes=_RECORDING_ROOM,
                         replaces_own=claimed)  # the empty file that claimed a default name is the session's
    except BaseException:
        lock.release()
        raise
    return lock


_RECORDING_ROOM = 50_000_000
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


def cmd_teach(args: argparse.Namespace) -> int:
    """``gpc teach``."""
    from gpc.app.sinks import ViewerError, ViewerProcess
    from viz.stream import Sinks

    ignore_file_size_signal()
    viewer = args.viewer or ("spawn" if has_display() else "none")
    _check_view_options(args)
    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        raise CLIError(f"--fps must be a positive number of steps per second, got {args.fps}")
    if not (args.checkpoint_seconds > 0):
        raise CLIError(f"--checkpoint-seconds must be a number > 0 (inf: at episode ends only), got "
                       f"{args.checkpoint_seconds}")
    if args.no_record and args.save is not None:
        raise CLIError(f"--save {args.save} and --no-record contradict each other: drop one")
    if args.max_steps == 0:
        raise CLIError("--max-steps caps every episode at that many steps and must be at least 1, got 0 (leave it "
                       "out for the environment's own limit)")
    person = args.teacher in ("keyboard", "mixed", "terminal")

    record = not args.no_record
    dashboard_on = record or viewer != "none"
    spec, env = resolve_env(args.env)
    viewer_process = None
    lock = None
    recording, claimed = None, False
    try:
        learner = learner_for(args, env, spec)
        if args.active_learning and not learner.has_gp_maps:
            raise CLIError("--active-learning asks with the human model's uncertainty, which COACH does not have: "
                           "use --learner gpc or gpc-ns")
        recording, claimed = _recording_path(args, spec, learner) if record else (None, False)
        lock = _check_outputs(args, learner, recording, env, claimed)
        teacher = teacher_for(args, env, spec)
        checkpoints = Checkpoints(learner, args.policy_out, seconds=args.checkpoint_seconds)
        observers: list = [checkpoints] + ([] if args.quiet else [ProgressBar()])
        dashboard = None
        keys_text = ""
        if person:
            from teachers.keyboard import describe_keymap

            keys_text = describe_keymap(teacher.person.keymap if args.teacher == "mixed" else teacher.keymap)
        if viewer != "none":
            try:
                viewer_process = ViewerProcess(viewer, bind=args.bind, port=args.port, web_port=args.web_port).start()
            except ViewerError as exc:
                if args.viewer is not None:  # asked for: the user must hear it failed
                    raise CLIError(str(exc)) from exc
                # The default (a display is set): the session goes on without a window, as it would without one.
                print(f"gpc: note: no viewer window ({str(exc).split('; if the display')[0]}); teaching without "
                      "one (--viewer serve shows it in a browser, --viewer none skips this)", file=sys.stderr)
                viewer = "none"
                dashboard_on = record
        sinks = Sinks(recording, viewer, viewer_process.grpc_url if viewer_process else None)
        fps = args.fps
        if person:
            fps = args.fps or float(env.metadata.get("render_fps") or 30)
            print(f"the keys ({fps:g} steps per second):\n{keys_text}", file=sys.stderr)
        _compile_notice(learner, args.quiet)
        if dashboard_on:
            dashboard = _dashboard(spec, env, sinks, args, keys_text, person=person, paced=fps is not None,
                                   session=_session_settings(args, spec, learner))
            observers.append(_KeepOpen(dashboard))
        if not args.quiet:
            how = (f"continuing {args.policy_in}" if args.policy_in is not None
                   else f"preset {args.preset or 'tuned'}")
            teacher_text = f"{args.teacher} teacher"
            if args.teacher in ("oracle", "mixed"):
                teacher_text += f" (γ {args.feedback_rate:g}, e {args.error_rate:g})"
            print(f"teaching {spec.name} ({spec.gym_id}) with {learner.name} ({how}), {teacher_text}, "
                  f"{plural(args.episodes, 'episode')}, seed {args.seed}", file=sys.stderr)
        if viewer_process is not None and viewer_process.url:
            print(f"the web viewer is at {viewer_process.url}", file=sys.stderr)
        code = 0
        with StopFlag() as stop:
            try:
                history = teach(env, learner, teacher, args.episodes, seed=args.seed, observers=observers,
                                stop=stop, max_steps=args.max_steps, fps=fps)
            except KeyboardInterrupt:  # a second Ctrl-C: the loop stopped at once; save what there is
                history = checkpoints.history or History()
                history.interrupted = True
            finally:
                stop.hold()  # from here on a signal never cuts the save or the summary short
                teacher.close()
                path = None
                if args.policy_out is not None:
                    path = checkpoints.save(final=True)
                    if path is None:
                        print(f"gpc: error: could not save the policy to {args.policy_out}: {checkpoints.failure()}"
                              + (f"; rebuild it from the recording with `gpc replay {recording} --policy-out "
                                 f"OTHER.npz`" if recording is not None else ""), file=sys.stderr)
                        code = EXIT_WRITE_FAILED
                    else:
                        print(f"policy saved to {path}", file=sys.stderr)
                if dashboard is not None:
                    try:
                        with stop.interruptible():
                            dashboard.close()
                    except KeyboardInterrupt:
                        _abandon(dashboard)
                        print("gpc: not waiting for the dashboard: the recording keeps what it has written (repair "
                              "it with `rerun rrd optimize` if `gpc inspect` says so)", file=sys.stderr)
                    if dashboard.worker_exitcode:
                        print(f"gpc: warning: the dashboard worker failed (exit code {dashboard.worker_exitcode}); "
                              "the session and its policy are not affected", file=sys.stderr)
                lock.release()
            if dashboard is not None and sinks.save is not None:
                print(f"recording saved to {sinks.save}: open it with `{viewer_hint(sinks.save)}`, summarise it "
                      f"with `gpc inspect {sinks.save}`", file=sys.stderr)
            eval_returns = None
            if args.eval_episodes and not history.interrupted:
                eval_returns = evaluate(env, learner, args.eval_episodes)
            late = sum(e.late_steps for e in history.episodes)
            if args.json:
                print(json.dumps(_session_json(history, eval_returns, late, fps, sinks.save if dashboard else None,
                                               args.policy_out and path, _session_settings(args, spec, learner))))
                print(summary_table(history, eval_returns), file=sys.stderr)
            else:
                print(summary_table(history, eval_returns))
            if args.teacher == "mixed":
                by = [sum(src == who for c in history.corrections for src in c.sources)
                      for who in ("person", "oracle")]
                print(f"corrections: {plural(by[0], 'correction')} by you, {by[1]} by the oracle", file=sys.stderr)
            _warn_active_learning(args, history)
            if fps and late:
                print(f"gpc: {plural(late, 'step')} fell more than a frame behind {fps:g} steps/s and were not made "
                      "up (try a lower --fps or a smaller --map-size)", file=sys.stderr)
        if code:
            return code
        if viewer_process is not None and viewer == "serve" and stop.signal is None and viewer_process.alive():
            _serve_until_interrupted(viewer_process)
        # Escape (the person ending the session) is a normal end; a signal is an interruption.
        return EXIT_INTERRUPTED if stop.signal is not None else 0
    finally:
        if lock is not None:
            lock.release()
        if claimed and recording.exists() and recording.stat().st_size == 0:  # nothing was recorded in it
            recording.unlink(missing_ok=True)
        env.close()
        if viewer == "serve" and viewer_process is not None:
            viewer_process.stop()


def _abandon(dashboard: Any) -> None:
    """Stop the dashboard worker now instead of waiting for it to catch up (a signal while waiting)."""
    process = getattr(dashboard, "_process", None)
    if process is not None and process.is_alive():
        process.terminate()
        process.join(5)


def _warn_active_learning(args: argparse.Namespace, history: History) -> None:
    """Active learning replaces γ with the query probability: say so when it asked far more often than γ."""
    steps = sum(e.steps for e in history.episodes)
    if not args.active_learning or not steps:
        return
    rate = sum(e.feedback_steps for e in history.episodes) / steps
    if rate > 2 * args.feedback_rate and rate > 0.02:
        print(f"gpc: note: with --active-learning the oracle corrected {rate:.2f} of the steps, far more than "
              f"γ = {args.feedback_rate:g}: it asks with c_a·σ_h + γ_c instead of γ (--set query_gain=... lowers it)",
              file=sys.stderr)


class _SilentTeacher:
    """A teacher that never corrects: runs a policy through the teaching loop so that a dashboard can watch it."""

    def __init__(self) -> None:
        self.control = SessionControl()

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset."""

    def advise(self, state: np.ndarray, action: Any) -> Feedback:
        """No feedback."""
        return Feedback(np.zeros(np.size(action.action), dtype=int))

    def close(self) -> None:
        """Nothing to close."""


def cmd_evaluate(args: argparse.Namespace) -> int:
    """``gpc evaluate``."""
    if args.episodes < 1:
        raise CLIError("--episodes must be at least 1 to evaluate a policy")
    try:
        learner = load_learner(args.policy)
    except PolicyFileError as exc:
        raise CLIError(str(exc)) from exc
    env_name = args.env or getattr(learner, "env_id", "")
    if not env_name:
        raise CLIError(f"{args.policy} does not say which environment it is for: pass --env ENV")
    watch = args.save is not None or (args.viewer or "none") != "none"
    if watch:
        _check_view_options(args)
    spec, env = resolve_env(env_name)
    lock = None
    viewer_process = None
    try:
        obs_dim = int(np.prod(env.observation_space.shape))
        if obs_dim != learner.observation_dim or env.action_space.shape != learner.action_low.shape:
            raise CLIError(
                f"{args.policy} expects {learner.observation_dim} states and {learner.action_low.size} actions; "
                f"{spec.name} has {obs_dim} and {env.action_space.shape[0]}"
            )
        if not watch:
            returns = evaluate(env, learner, args.episodes, seed=args.seed)
        else:
            returns, lock, viewer_process = _evaluate_watched(args, spec, env, learner)
    finally:
        if lock is not None:
            lock.release()
        env.close()
        if viewer_process is not None and args.viewer == "serve":
            viewer_process.stop()
    if args.json:
        print(json.dumps({"returns": returns.tolist(), "mean": float(returns.mean()), "std": float(returns.std())}))
    else:
        print(f"{spec.name}: {returns.mean():.1f} ± {returns.std():.1f} over {plural(len(returns), 'episode')} "
              f"(min {returns.min():.1f}, max {returns.max():.1f})")
    if args.save is not None:
        print(f"recording saved to {args.save}: open it with `{viewer_hint(args.save)}`", file=sys.stderr)
    return 0


def _evaluate_watched(args: argparse.Namespace, spec: Any, env: Any, learner: Any) -> tuple[np.ndarray, Any, Any]:
    """The policy run through the teaching loop without feedback, with the dashboard recording or showing it."""
    from gpc.app.sinks import ViewerError, ViewerProcess
    from viz.stream import Sinks

    ignore_file_size_signal()
    if args.save is not None and args.save.suffix != ".rrd":
        raise CLIError(f"--save expects a path ending in .rrd, got {args.save}")
    lock = OutputLock([args.save]).acquire()
    if args.save is not None:
        check_output(args.save, "the recording", overwrite=args.overwrite, flag="--save", need_bytes=_RECORDING_ROOM)
    viewer_process = None
    if args.viewer not in (None, "none"):
        try:
            viewer_process = ViewerProcess(args.viewer, bind=args.bind, port=args.port,
                                           web_port=args.web_port).start()
        except ViewerError as exc:
            lock.release()
            raise CLIError(str(exc)) from exc
        if viewer_process.url:
            print(f"the web viewer is at {viewer_process.url}", file=sys.stderr)
    sinks = Sinks(args.save, args.viewer or "none", viewer_process.grpc_url if viewer_process else None)
    dashboard = _dashboard(spec, env, sinks, args, "", person=False, paced=args.fps is not None,
                           label="no feedback (evaluating a saved policy)",
                           session={"env": spec.name, "learner": learner.name, "policy_in": str(args.policy),
                                    "seed": args.seed})
    with StopFlag() as stop:
        history = teach(env, learner, _SilentTeacher(), args.episodes, seed=args.seed, observers=[dashboard],
                        stop=stop, fps=args.fps, evaluation=True)
    return history.returns, lock, viewer_process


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


def _session_settings(args: argparse.Namespace, spec: Any, learner: Any) -> dict:
    """What the session was, as the command line made it.

    Env, learner, its preset (or the policy it continues) and the settings changed with ``--set``, the teacher
    as it behaved (the oracle's options, a teacher model, credit assignment), the seed and the version of gpc.
    The learner's resolved settings are in the recording's header beside it.
    """
    import gpc

    policy_in = getattr(args, "policy_in", None)
    out = {"env": spec.name, "learner": learner.name,
           "preset": None if policy_in is not None else str(getattr(args, "preset", None) or "tuned"),
           "policy_in": None if policy_in is None else str(policy_in),
           "set": {key: value for key, value in getattr(args, "settings", None) or []},
           "teacher": args.teacher, "seed": args.seed, "gpc_version": gpc.__version__}
    if args.teacher in ("oracle", "mixed"):
        out.update(feedback_rate=args.feedback_rate, error_rate=args.error_rate, delta=args.delta,
                   feedback_schedule=args.feedback_schedule, active_learning=bool(args.active_learning))
    models = getattr(args, "teacher_model", None)
    if models:
        out["teacher_model"] = [repr(m) for m in models]
    credit_delay = getattr(learner.config, "credit_delay", None)
    if credit_delay is not None:
        out["credit_delay_steps"] = int(credit_delay)
    return out


def _session_json(history: Any, eval_returns: Any, late: int, fps: float | None, recording: Path | None,
                  policy: Path | None, settings: dict | None = None) -> dict:
    """``gpc teach --json``: the session's results for machines (``settings``: ``_session_settings``)."""
    intervals = np.asarray(history.step_intervals, dtype=np.float64) * 1e3
    paced = {}
    if fps is not None and intervals.size:
        paced = {"step_interval_ms": {"p50": float(np.percentile(intervals, 50)),
                                      "p99": float(np.percentile(intervals, 99)), "max": float(intervals.max()),
                                      "over_30": int(np.sum(intervals > 30.0))}}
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

