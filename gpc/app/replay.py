"""``gpc replay``: rebuild a session's learner from its recording, or feed its corrections to another learner.

A recording of ``gpc teach`` holds the session's log (``viz.replaylog``): the learner's kind and config, the
policy it started from, and every step with its state, action and feedback, in order. Replaying the same
learner's updates in the same order gives the same policy, to the last bit (the updates are deterministic);
``--learner`` feeds the same corrections to another learner offline. A recording cut short (the session was
killed) is read as it is when it can be, or from a repaired copy made with ``rerun rrd optimize``; the
original is never changed. A Minari dataset of ``gpc export`` (``gpc.app.datasets``) holds the same log, and
rebuilds the same policy.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gpc.app.common import CLIError, plural, preset_learner, resolve_env, setting_pair
from gpc.app.options import OptionGroup, option
from gpc.app.outputs import Outputs, ignore_file_size_signal, policy_bytes_bound, writing
from gpc.learner import PolicyFileError
from gpc.registry import LEARNERS, learner_names, load_learner
from gpc.settings import SettingError, parse_setting

__all__ = ["ReplayOptions", "add_replay", "cmd_replay", "replay_log"]


@dataclass(frozen=True)
class ReplayOptions(OptionGroup):
    """Which recording, where its policy goes, and which learner learns from it."""

    recording: Path = option(Path(), "a recording of `gpc teach`, or a Minari dataset of `gpc export` (its id, or its "
                                     "folder)", positional=True, type=Path, metavar="RECORDING.rrd|DATASET")
    policy_out: Path = option(Path(), "where to save the policy", type=Path, metavar="PATH.npz", required=True)
    learner: str | None = option(None, "feed the corrections to this learner instead of the session's own (its "
                                       "preset for the environment; --set changes it)", choices=learner_names())
    preset: str = option("tuned", "with --learner: the preset to start from: tuned (the default), paper, or a preset "
                                  "file (TOML) as `gpc tune` writes it", metavar="tuned|paper|FILE")
    settings: tuple[tuple[str, str], ...] = option(
        (), "with --learner: override a setting of the other learner (repeatable)", flag="--set", type=setting_pair,
        action="append", metavar="KEY=VALUE")
    run: str | None = option(None, "with a dataset of several sessions: the one to replay (its name, as the "
                                   "episodes' metadata `run` says)", metavar="NAME")
    overwrite: bool = option(False, "replace an existing --policy-out file", action="store_true")
    json: bool = option(False, "print what was replayed as JSON on stdout", action="store_true")

    def check(self) -> None:
        """The policy is a ``.npz``; ``--set`` and ``--preset`` change another learner."""
        if self.policy_out.suffix != ".npz":
            raise CLIError(f"--policy-out expects a path ending in .npz, got {self.policy_out}")
        if self.learner is None and self.settings:
            raise CLIError("--set changes another learner's settings: use it with --learner")


def add_replay(sub: Any) -> None:
    """The ``replay`` subcommand's arguments."""
    parser = sub.add_parser(
        "replay", help="rebuild a session's policy from its recording (or teach another learner with it)",
        description="Rebuild the learner of a `gpc teach` session from its recording: the same corrections in the "
                    "same order give the same policy. With --learner, feed the same corrections to another "
                    "learner offline. A recording cut short by a crash is read from a repaired copy (the "
                    "original is left as it is). A Minari dataset of `gpc export` (its id, found as Minari finds "
                    "it, or its folder) rebuilds the same policy as the recording it was exported from.")
    ReplayOptions.add_to(parser)


def _read(path: Path) -> tuple[Any, bool]:
    """The session log, read from the file or, if it is damaged, from a repaired copy; and whether repaired."""
    from viz.inspect import RecordingError, read_session

    try:
        return read_session(path), False
    except RecordingError as first:
        if not path.is_file() or path.read_bytes()[:4] != b"RRF2":
            raise CLIError(str(first)) from first
        from gpc.app.sinks import rerun_executable

        with tempfile.TemporaryDirectory(prefix="gpc-replay-") as folder:
            copy, repaired = Path(folder) / "copy.rrd", Path(folder) / "repaired.rrd"
            shutil.copyfile(path, copy)
            run = subprocess.run([rerun_executable(), "rrd", "optimize", str(copy), "-o", str(repaired)],
                                 capture_output=True, text=True, timeout=600)
            if run.returncode != 0 or not repaired.is_file():
                raise CLIError(f"{first} (a repaired copy could not be made either)") from first
            print(f"gpc: {path} is damaged (cut short?); reading a repaired copy, the original is left as it is",
                  file=sys.stderr)
            try:
                return read_session(repaired), True
            except RecordingError as exc:
                raise CLIError(f"{path}: even a repaired copy cannot be read ({exc})") from exc


def _session_learner(log: Any, env: Any) -> Any:
    """The learner as the session started: its policy file if it had one, else built from the logged config."""
    header = log.header
    kind = header["learner"]
    if kind not in LEARNERS:
        raise CLIError(f"the recording's learner {kind!r} is not one of {', '.join(LEARNERS)}")
    if log.initial_policy:
        with tempfile.TemporaryDirectory() as folder:
            start = Path(folder) / "initial.npz"
            start.write_bytes(log.initial_policy)
            try:
                return load_learner(start)
            except PolicyFileError as exc:
                raise CLIError(f"the recording's starting policy cannot be read: {exc}") from exc
    entry = LEARNERS[kind]
    try:
        config = entry.config_type(**header["config"])
        return entry.build(config, env, header.get("env_id") or header["env"], {})
    except (TypeError, ValueError) as exc:
        raise CLIError(f"the recording's learner config cannot be used: {exc}") from exc


ROUNDING = 1e-9
"""The largest action difference that is rounding: a recording of another build of gpc (its compiled kernels' fast-math
flags, its BLAS) replays to within ~1e-15 per step, while a lost step or another learner moves actions by far more."""


def replay_log(log: Any, learner: Any, check_actions: bool = True,
               observe: Callable[[Any, Any], None] | None = None) -> dict[str, Any]:
    """Feed a session log's steps to ``learner`` in order: act on every state, correct where the teacher did.

    Args:
        log: a ``viz.replaylog.SessionLog``.
        learner: the learner to teach (changed in place).
        check_actions: count the steps where the learner's action differs from the logged one (for the
            session's own learner: zero when the replay follows the session exactly).
        observe: called after every step with what the learner did (``Action``) and what its correction changed
            (``Update``, or None without one).

    Returns:
        ``{"steps", "corrections", "episodes", "action_mismatches", "action_max_difference"}``: the steps whose
        action differs from the logged one in any bit, and the largest such difference.
    """
    episodes, corrected, states, actions, hs = log.split()
    if states.shape[1] != learner.observation_dim or actions.shape[1] != learner.action_dim:
        raise CLIError(f"the recording has {states.shape[1]} states and {actions.shape[1]} actions; the learner "
                       f"takes {learner.observation_dim} and {learner.action_dim}")
    mismatches = 0
    largest = 0.0
    previous = None
    for episode, fix, s, a, h in zip(episodes.tolist(), corrected.tolist(), states, actions, hs, strict=True):
        if episode != previous:
            learner.new_episode()
            previous = episode
        action = learner.act(s)
        if check_actions and not np.array_equal(action.action, a):
            mismatches += 1
            largest = max(largest, float(np.max(np.abs(action.action - a))))
        update = learner.correct(s, a, h) if fix else None
        if observe is not None:
            observe(action, update)
    return {"steps": int(len(episodes)), "corrections": int(corrected.sum()),
            "episodes": int(np.unique(episodes).size), "action_mismatches": mismatches,
            "action_max_difference": largest}


def cmd_replay(args: argparse.Namespace) -> int:
    """``gpc replay``."""
    options = ReplayOptions.from_args(args)
    ignore_file_size_signal()
    from gpc.app.datasets import dataset_source, read_dataset_log

    dataset = dataset_source(options.recording)
    if dataset is not None:
        log, repaired = read_dataset_log(dataset, options.run), False
    elif options.run is not None:
        raise CLIError(f"--run chooses a session of a dataset; {options.recording} is a recording, which holds one")
    else:
        log, repaired = _read(options.recording)
    for note in getattr(log, "notes", ()):
        print(f"gpc: note: {options.recording}: {note}", file=sys.stderr)
    if log is None:
        raise CLIError(f"{options.recording} holds no session log (not recorded by `gpc teach`, or by a version "
                       "before `gpc replay`): there is nothing to replay")
    header = log.header
    with contextlib.ExitStack() as stack:
        spec, env = resolve_env(header.get("gym_id") or header["env"])
        stack.callback(env.close)
        session_kind = header["learner"]
        same = options.learner is None or options.learner == session_kind and not options.settings
        learner = _session_learner(log, env) if same else _other_learner(options, env, spec)
        need = policy_bytes_bound(learner, log.corrections)
        stack.enter_context(Outputs()).file(options.policy_out, "the policy", overwrite=options.overwrite,
                                            flag="--policy-out", need_bytes=need)
        result = replay_log(log, learner, check_actions=same)
        with writing(options.policy_out, "the policy"):
            path = learner.save(options.policy_out)
    planned = int(header.get("episodes") or 0)
    cut = result["episodes"] < planned
    result.update({"recording": str(options.recording), "repaired": repaired, "policy": str(path),
                   "learner": learner.name, "session_learner": session_kind, "same_learner": same,
                   "planned_episodes": planned})
    if options.json:
        print(json.dumps(result))
    print(f"replayed {plural(result['corrections'], 'correction')} over {plural(result['steps'], 'step')} "
          f"({plural(result['episodes'], 'episode')}{f' of {planned}, cut short' if cut else ''}) into a "
          f"{learner.name} learner: policy saved to {path}", file=sys.stderr)
    if same and result["action_mismatches"] and result["action_max_difference"] <= ROUNDING:
        print(f"gpc: note: at {plural(result['action_mismatches'], 'step')} the rebuilt learner's actions differ from "
              f"the session's by at most {result['action_max_difference']:.1e}: rounding, not a lost step (the "
              "recording was made by a gpc whose compiled arithmetic rounded otherwise); the policy is the session's "
              "to that precision", file=sys.stderr)
    elif same and result["action_mismatches"]:
        print(f"gpc: warning: at {plural(result['action_mismatches'], 'step')} the rebuilt learner acted otherwise "
              "than the session's: the recording may have lost steps, and the policy differs from the session's",
              file=sys.stderr)
    if not same:
        print(f"gpc: note: {learner.name} learned from corrections given to {session_kind}'s actions; it would have "
              "acted otherwise, and the teacher would have corrected otherwise (docs/guarantees.md)", file=sys.stderr)
    return 0


def _other_learner(options: ReplayOptions, env: Any, spec: Any) -> Any:
    """The learner of ``--learner``, from ``--preset`` and ``--set``.

    The preset is a built-in one or a preset file, as ``gpc teach --preset`` takes it.
    """
    name = options.learner or "gpc"
    config_type = LEARNERS[name].config_type
    try:
        overrides = {key: parse_setting(config_type, key, raw) for key, raw in options.settings}
    except (ValueError, TypeError, SettingError) as exc:
        raise CLIError(str(exc)) from exc
    return preset_learner(name, env, spec, options.preset, overrides)
