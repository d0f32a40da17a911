"""``gpc teach`` and ``gpc evaluate``.

A teaching session with its teacher, observers and outputs; and a saved policy run without feedback.
"""

from __future__ import annotations

import argparse
import json
import math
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
    probability,
    resolve_env,
    setting_pair,
    teacher_for,
)
from gpc.app.progress import ProgressBar, summary_table
from gpc.app.teacher_options import add_teacher_options
from gpc.learner import PolicyFileError
from gpc.loop import evaluate, teach
from gpc.registry import learner_names, load_learner

__all__ = ["add_evaluate", "add_teach", "cmd_evaluate", "cmd_teach"]


def add_teach(sub: Any) -> None:
    """The ``teach`` subcommand's arguments."""
    parser = sub.add_parser("teach", help="run a teaching session", description="Run a teaching session.")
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
                       help="pace the session at this many steps per second, whoever teaches (default: the env's "
                            "own frame rate when a person teaches, flat out for the oracle; lower it to give "
                            "yourself more time)")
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
                       help="switch the adaptive learning rate off: use the constant rate r_c (fixed_rate)")
    parser.add_argument("--preset", default=None, choices=("tuned", "paper"),
                       help="tuned presets (the default) or the paper's Table II values")
    parser.add_argument("--set", dest="settings", type=setting_pair, action="append", default=[], metavar="KEY=VALUE",
                       help="override a learner setting, e.g. --set constant_rate=0.1 (repeatable)")
    parser.add_argument("--max-steps", type=count, default=None, help="cap every episode at this many steps")
    parser.add_argument("--eval-episodes", type=count, default=0,
                       help="after teaching, evaluate the policy without feedback on this many episodes")
    parser.add_argument("--policy-out", type=Path, default=None, metavar="PATH.npz", help="save the learner here")
    parser.add_argument("--policy-in", type=Path, default=None, metavar="PATH.npz",
                       help="continue teaching a saved learner")
    parser.add_argument("--save", type=Path, default=None, metavar="PATH.rrd",
                       help="the recording to write (default: recordings/<env>-<learner>-<teacher>-<time>.rrd)")
    parser.add_argument("--no-record", action="store_true", help="write no recording")
    parser.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                        help="with --viewer serve: the address the web viewer listens on (default 127.0.0.1, this "
                             "machine only; 0.0.0.0 for every interface)")
    parser.add_argument("--port", type=_port, default=9876,
                        help="the viewer's gRPC port, which the session streams to (default 9876)")
    parser.add_argument("--web-port", type=_port, default=9090,
                        help="with --viewer serve: the web viewer's HTTP port (default 9090)")
    parser.add_argument("--viewer", default=None, choices=("spawn", "serve", "none"),
                       help="spawn the native Rerun viewer, serve the web viewer (on after the session until "
                            "Ctrl-C), or none "
                            "(default: spawn when a display is there, none otherwise)")
    parser.add_argument("--map-size", type=count, default=64, help="grid points per side of the maps (default 64)")
    parser.add_argument("--map-every", type=count, default=None, metavar="N",
                       help="draw the maps after every N corrections and at every episode's end (default 5; 1 "
                            "when a person teaches)")
    parser.add_argument("--frame-hz", type=float, default=None,
                       help="frames per second of the session's own clock, paced or not (default 5; every frame "
                            "when a person teaches; 0: every frame)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object with the session's results on stdout (the rest goes to stderr)")
    add_teacher_options(parser)



def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number from 1 to 65535, got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number from 1 to 65535, got {value}")
    return value


def add_evaluate(sub: Any) -> None:
    """The ``evaluate`` subcommand's arguments."""
    parser = sub.add_parser("evaluate", help="run a saved policy without feedback",
                        description="Run a saved policy without feedback and report its returns.")
    parser.add_argument("policy", type=Path, metavar="POLICY.npz")
    parser.add_argument("--episodes", type=count, default=10, help="episodes, at least 1 (default 10)")
    parser.add_argument("--seed", type=count, default=10_000, help="seed of the evaluation episodes (default 10000)")
    parser.add_argument("--env", default=None, help="the environment (default: the one the policy was taught on)")
    parser.add_argument("--json", action="store_true", help='print {"returns": [...], "mean": ..., "std": ...}')


def _recording_path(args: argparse.Namespace, spec: object, learner: object) -> Path:
    if args.save is not None:
        if args.save.suffix != ".rrd":
            raise CLIError(f"--save expects a path ending in .rrd, got {args.save}")
        return args.save
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("recordings") / f"{spec.name.replace('/', '_')}-{learner.name}-{args.teacher}-{stamp}.rrd"


def _dashboard(spec: Any, env: Any, sinks: Any, args: argparse.Namespace, keys_text: str, person: bool,
               paced: bool) -> Any:
    """The dashboard worker: a person watches in real time (every frame, maps as fresh as a correction)."""
    from viz.worker import BackgroundDashboard, DashboardOptions

    env_fps = float(env.metadata.get("render_fps") or 30)
    frame_hz = args.frame_hz if args.frame_hz is not None else (0.0 if person else 5.0)
    frame_every = max(1, round(env_fps / frame_hz)) if frame_hz > 0 else 1
    map_every = args.map_every if args.map_every is not None else (1 if person else 5)
    options = DashboardOptions(
        save=sinks.save, viewer=sinks.viewer, grpc_url=sinks.grpc_url, map_size=args.map_size, map_every=map_every,
        frame_every=frame_every,
        teacher_label={"keyboard": "person", "mixed": "oracle (and a person)"}.get(args.teacher,
                                                                                 "simulated teacher (oracle)"),
        keys_text=keys_text, live=paced,
    )
    return BackgroundDashboard(spec, options)


def cmd_teach(args: argparse.Namespace) -> int:
    """``gpc teach``."""
    from gpc.app.sinks import ViewerError, ViewerProcess
    from viz.stream import Sinks

    viewer = args.viewer or ("spawn" if has_display() else "none")
    if not 4 <= args.map_size <= 512 or (args.map_every is not None and args.map_every < 1):
        raise CLIError(f"--map-size must be from 4 to 512 and --map-every ≥ 1, got {args.map_size} and "
                       f"{args.map_every}")
    if args.frame_hz is not None and not (math.isfinite(args.frame_hz) and args.frame_hz >= 0):
        raise CLIError(f"--frame-hz must be a number ≥ 0 (0: every frame), got {args.frame_hz}")
    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        raise CLIError(f"--fps must be a positive number of steps per second, got {args.fps}")
    person = args.teacher in ("keyboard", "mixed", "terminal")

    record = not args.no_record
    dashboard_on = record or viewer != "none"
    spec, env = resolve_env(args.env)
    viewer_process = None
    try:
        learner = learner_for(args, env, spec)
        if args.active_learning and not learner.has_gp_maps:
            raise CLIError("--active-learning asks with the human model's uncertainty, which COACH does not have: "
                           "use --learner gpc or gpc-ns")
        teacher = teacher_for(args, env, spec)
        observers: list = [] if args.quiet else [ProgressBar()]
        dashboard = None
        keys_text = ""
        if person:
            from teachers.keyboard import describe_keymap

            keys_text = describe_keymap(teacher.person.keymap if args.teacher == "mixed" else teacher.keymap)
        if viewer != "none":
            try:
                viewer_process = ViewerProcess(viewer, bind=args.bind, port=args.port, web_port=args.web_port).start()
            except ViewerError as exc:
                raise CLIError(str(exc)) from exc
        sinks = Sinks(_recording_path(args, spec, learner) if record else None, viewer,
                      viewer_process.grpc_url if viewer_process else None)
        fps = args.fps
        if person:
            fps = args.fps or float(env.metadata.get("render_fps") or 30)
            print(f"the keys ({fps:g} steps per second):\n{keys_text}", file=sys.stderr)
        if dashboard_on:
            dashboard = _dashboard(spec, env, sinks, args, keys_text, person=person, paced=fps is not None)
            observers.append(dashboard)
        if not args.quiet:
            print(f"teaching {spec.name} ({spec.gym_id}) with {learner.name}, {args.teacher} teacher, "
                  f"{args.episodes} episodes, seed {args.seed}", file=sys.stderr)
        if viewer_process is not None and viewer_process.url:
            print(f"the web viewer is at {viewer_process.url}", file=sys.stderr)
        with StopFlag() as stop:
            try:
                history = teach(env, learner, teacher, args.episodes, seed=args.seed, observers=observers,
                                    stop=stop, max_steps=args.max_steps, fps=fps)
            finally:
                teacher.close()
                if dashboard is not None:
                    dashboard.close()
                    if dashboard.worker_exitcode:
                        print(f"gpc: warning: the dashboard worker failed (exit code {dashboard.worker_exitcode}); "
                              "the session and its policy are not affected", file=sys.stderr)
                path = None
                if args.policy_out is not None:
                    path = learner.save(args.policy_out)
                    print(f"policy saved to {path}", file=sys.stderr)
        if dashboard is not None and sinks.save is not None:
            beside = Path(sys.executable).with_name("rerun")
            viewer_cmd = str(beside) if beside.exists() else "rerun"
            print(f"recording saved to {sinks.save}: open it with `{viewer_cmd} {sinks.save}` "
                  f"or summarise it with `gpc inspect {sinks.save}`", file=sys.stderr)
        eval_returns = None
        if args.eval_episodes and not history.interrupted:
            eval_returns = evaluate(env, learner, args.eval_episodes)
        late = sum(e.late_steps for e in history.episodes)
        if args.json:
            print(json.dumps(_session_json(history, eval_returns, late, fps, sinks.save if dashboard else None,
                                           args.policy_out and path)))
            print(summary_table(history, eval_returns), file=sys.stderr)
        else:
            print(summary_table(history, eval_returns))
        if args.teacher == "mixed":
            from gpc.app.common import plural

            by = [sum(src == who for c in history.corrections for src in c.sources) for who in ("person", "oracle")]
            print(f"corrections: {plural(by[0], 'correction')} by you, {by[1]} by the oracle", file=sys.stderr)
        if fps and late:
            print(f"gpc: {late} steps fell more than a frame behind {fps:g} steps/s and were not made up "
                  "(try a lower --fps or a smaller --map-size)", file=sys.stderr)
        if viewer_process is not None and viewer == "serve" and stop.signal is None and viewer_process.alive():
            _serve_until_interrupted(viewer_process)
        # Escape (the person ending the session) is a normal end; a signal is an interruption.
        return EXIT_INTERRUPTED if stop.signal is not None else 0
    finally:
        env.close()
        if viewer == "serve" and viewer_process is not None:
            viewer_process.stop()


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
    spec, env = resolve_env(env_name)
    try:
        obs_dim = int(np.prod(env.observation_space.shape))
        if obs_dim != learner.observation_dim or env.action_space.shape != learner.action_low.shape:
            raise CLIError(
                f"{args.policy} expects {learner.observation_dim} states and {learner.action_low.size} actions; "
                f"{spec.name} has {obs_dim} and {env.action_space.shape[0]}"
            )
        returns = evaluate(env, learner, args.episodes, seed=args.seed)
    finally:
        env.close()
    if args.json:
        print(json.dumps({"returns": returns.tolist(), "mean": float(returns.mean()), "std": float(returns.std())}))
    else:
        print(f"{spec.name}: {returns.mean():.1f} ± {returns.std():.1f} over {len(returns)} episodes "
              f"(min {returns.min():.1f}, max {returns.max():.1f})")
    return 0


def _serve_until_interrupted(viewer: Any) -> None:
    """Keep the web viewer serving the finished session until Ctrl-C (or SIGTERM)."""
    print(f"the session is over; the web viewer goes on serving it at {viewer.url} — press Ctrl-C to stop",
          file=sys.stderr)

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        viewer.wait()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)


def _session_json(history: Any, eval_returns: Any, late: int, fps: float | None, recording: Path | None,
                  policy: Path | None) -> dict:
    """``gpc teach --json``: the session's results for machines."""
    intervals = np.asarray(history.step_intervals, dtype=np.float64) * 1e3
    paced = {}
    if fps is not None and intervals.size:
        paced = {"step_interval_ms": {"p50": float(np.percentile(intervals, 50)),
                                      "p99": float(np.percentile(intervals, 99)), "max": float(intervals.max()),
                                      "over_30": int(np.sum(intervals > 30.0))}}
    return {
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

