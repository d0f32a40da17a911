"""``gpc evaluate``: a saved policy run without feedback, optionally recorded or shown by the dashboard."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from gpc.app.common import EXIT_INTERRUPTED, CLIError, StopFlag, WriteFailed, count, plural, resolve_env
from gpc.app.options import OptionGroup, OrNone, OutputOptions, ViewOptions, option
from gpc.app.outputs import Outputs, ignore_file_size_signal
from gpc.app.teach import RECORDING_ROOM, recording_problem
from gpc.app.watch import dashboard_for, open_viewer, viewer_hint
from gpc.learner import PolicyFileError
from gpc.loop import evaluate, teach
from gpc.protocols import Feedback, SessionControl
from gpc.registry import load_learner
from gpc.settings import Integer, Real
from gpc.stats import sample_sd

__all__ = ["EvaluateOptions", "add_evaluate", "cmd_evaluate"]


@dataclass(frozen=True)
class EvaluateOptions(OptionGroup):
    """Which policy, on which env, for how many episodes and from which seed."""

    title: ClassVar[str] = "the evaluation"

    policy: Path = option(Path(), "the saved policy", positional=True, type=Path, metavar="POLICY.npz")
    episodes: int = option(10, "episodes, at least 1 (default 10)", type=count, constraint=Integer(1),
                           message="{flag} must be at least 1 to evaluate a policy, got {value}")
    seed: int = option(10_000, "seed of the evaluation episodes (default 10000)", type=count)
    env: str | None = option(None, "the environment (default: the one the policy was taught on)")
    json: bool = option(False, 'print {"returns": [...], "mean": ..., "std": ...} (std: the sample standard '
                               'deviation, null for one episode)', action="store_true")
    fps: float | None = option(None, "with --save or --viewer, pace the episodes at this many steps per second",
                               type=float, constraint=OrNone(Real(0.0, None, low_open=True)),
                               message="{flag} must be a positive number of steps per second, got {value}")


def add_evaluate(sub: Any) -> None:
    """The ``evaluate`` subcommand's arguments."""
    parser = sub.add_parser("evaluate", help="run a saved policy without feedback",
                            description="Run a saved policy without feedback and report its returns.")
    EvaluateOptions.add_to(parser)
    OutputOptions.add_to(parser, only=("save", "overwrite"), help={
        "save": "record the episodes with the dashboard (the policy's maps and frames) to watch them later (the "
                "same episodes and returns as without it)",
        "overwrite": "replace an existing --save file"})
    ViewOptions.add_to(parser, help={
        "viewer": "show the episodes live: spawn the native viewer, serve the web viewer, or none (the default)",
        "bind": "with --viewer serve: the address", "port": "the viewer's gRPC port (default 9876)",
        "web_port": "the web viewer's port (default 9090)", "map_every": argparse.SUPPRESS,
        "frame_hz": "frames per second of the recording's clock (default 5; 0: every frame)"})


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
    options, view = EvaluateOptions.from_args(args), ViewOptions.from_args(args)
    output = OutputOptions.from_args(args)
    try:
        learner = load_learner(options.policy)
    except PolicyFileError as exc:
        raise CLIError(str(exc)) from exc
    env_name = options.env or getattr(learner, "env_id", "")
    if not env_name:
        raise CLIError(f"{options.policy} does not say which environment it is for: pass --env ENV")
    with contextlib.ExitStack() as stack:
        spec, env = resolve_env(env_name)
        stack.callback(env.close)
        obs_dim = int(np.prod(env.observation_space.shape))
        if obs_dim != learner.observation_dim or env.action_space.shape != learner.action_low.shape:
            raise CLIError(
                f"{options.policy} expects {learner.observation_dim} states and {learner.action_low.size} actions; "
                f"{spec.name} has {obs_dim} and {env.action_space.shape[0]}"
            )
        if output.save is None and (view.viewer or "none") == "none":
            returns, interrupted = evaluate(env, learner, options.episodes, seed=options.seed), False
        else:
            returns, interrupted = _evaluate_watched(options, view, output, spec, env, learner, stack)
    if not len(returns):  # interrupted before the first episode ended
        print("gpc: interrupted before an episode ended: no return to report", file=sys.stderr)
        return EXIT_INTERRUPTED
    sd = sample_sd(returns)  # over the episodes, as gpc reproduce gives it over seeds (None: a single episode)
    if options.json:
        print(json.dumps({"returns": returns.tolist(), "mean": float(returns.mean()),
                          "std": sd if np.isfinite(sd) else None}))
    else:
        spread = f" ± {sd:.1f}" if np.isfinite(sd) else ""
        print(f"{spec.name}: {returns.mean():.1f}{spread} over {plural(len(returns), 'episode')} "
              f"(min {returns.min():.1f}, max {returns.max():.1f})")
    if output.save is not None:
        print(f"recording saved to {output.save}: open it with `{viewer_hint(output.save)}`", file=sys.stderr)
    return EXIT_INTERRUPTED if interrupted else 0


def _evaluate_watched(options: EvaluateOptions, view: ViewOptions, output: OutputOptions, spec: Any, env: Any,
                      learner: Any, stack: contextlib.ExitStack) -> tuple[np.ndarray, bool]:
    """The policy run through the teaching loop without feedback, with the dashboard recording or showing it.

    Returns:
        The returns, and whether a signal cut the episodes short (the recording is closed and verified then too).
    """
    ignore_file_size_signal()
    if output.save is not None and output.save.suffix != ".rrd":
        raise CLIError(f"--save expects a path ending in .rrd, got {output.save}")
    outputs = stack.enter_context(Outputs())
    if output.save is not None:  # written in place by the dashboard worker: the file itself is locked too
        outputs.file(output.save, "the recording", overwrite=output.overwrite, flag="--save",
                     need_bytes=RECORDING_ROOM, in_place=True)
    mode, process = open_viewer(view, "none", stack)
    if process is not None and process.url:
        print(f"the web viewer is at {process.url}", file=sys.stderr)
    dashboard = dashboard_for(spec, env, output.save, mode, process, view, person=False, paced=options.fps is not None,
                              label="no feedback (evaluating a saved policy)",
                              session={"env": spec.name, "learner": learner.name, "policy_in": str(options.policy),
                                       "seed": options.seed})
    with StopFlag() as stop:
        history = teach(env, learner, _SilentTeacher(), options.episodes, seed=options.seed, observers=[dashboard],
                        stop=stop, fps=options.fps, evaluation=True)
    problem = recording_problem(output.save, history)
    if problem:
        raise WriteFailed(f"the recording is not whole: {problem}")
    return history.returns, stop.signal is not None
