"""Sessions as datasets: ``gpc export`` writes recordings as one Minari dataset, ``gpc replay`` reads it back.

A recording's session log (``viz.replaylog``) holds the learner, its config and seed, and every step's state,
action and feedback; it does not hold what Minari needs besides (rewards, terminations and truncations, the
state after the last step) nor what the learner computed (the learning rate r, σ_p, σ_h). Both are deterministic
functions of what it holds, so ``gpc export`` recomputes them and checks that they agree with the recording:

- the environment is re-stepped from each episode's recorded seed with the recorded actions, and every state it
  reaches must equal the logged one bit for bit (and every return the dashboard logged), else the recording is
  refused: its environment is not the one installed here;
- the session's learner is rebuilt as ``gpc replay`` rebuilds it, and must act exactly as the session did at
  every step; its ``Action`` and ``Update`` give σ_p, σ_h, r, the corrected action and whether it replaced an
  entry.

This reads every recording made so far; extending the log instead would have left them out. Who gave each
correction is the teacher's kind (``gpc.app.registry.TEACHERS``), and for a teacher of two kinds (the oracle and
a person) the dashboard's feedback lines, which name the giver of every correction.

One Minari episode per teaching episode (``EpisodeBuffer``s built here: Minari's ``DataCollector`` needs jax),
in Minari's HDF5 back end, which keeps scalar and nested ``infos``. As Minari's ``DataCollector`` stores the info
of ``env.step``, row t + 1 of every ``infos`` array is about step t (``actions[t]``) and row 0 about the reset.
The dataset is written in a hidden folder beside its place and renamed into it when complete.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import dataclasses
import json
import os
import re
import shutil
import signal
import sys
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from gpc.app.common import CLIError, plural, resolve_env
from gpc.app.options import OptionGroup, option
from gpc.app.outputs import OutputLock, check_output, ignore_file_size_signal
from gpc.app.registry import TEACHERS, describe_teacher
from gpc.loop import RESET_ROLES, episode_seed

__all__ = [
    "DATASET_FORMAT",
    "INFOS",
    "MINARI_VERSION",
    "SOURCES",
    "ExportOptions",
    "add_export",
    "cmd_export",
    "dataset_source",
    "read_dataset_log",
    "require_minari",
]

DATASET_FORMAT = 1
"""The version of what ``gpc export`` adds to a Minari dataset (its ``gpc`` metadata and ``infos``)."""

MINARI_VERSION = "0.5.4"
"""The oldest Minari tested (pyproject's ``minari`` extra asks for it)."""

INSTALL = 'pip install "gpc[minari]"'

SOURCES = {"": 0, "oracle": 1, "person": 2}
"""``infos["source"]``: who gave a correction; -1 where the recording does not say."""

UNKNOWN_SOURCE = -1

INFOS = {
    "step": "the session's step index (the recording's `step` timeline); -1 in row 0",
    "corrected": "whether the teacher corrected the step (any h ≠ 0)",
    "h": "the correction per action dimension: +1 asks for more, -1 for less, 0 none",
    "source": "who gave it, per action dimension: 0 nobody, 1 the oracle, 2 a person, -1 the recording does not say",
    "learning_rate": "the learning rate r per action dimension (Alg. 2, line 8); NaN where not corrected",
    "target": "the corrected action a + r·h that entered the policy's dictionary; NaN where not corrected",
    "replaced": "whether that entry replaced the nearest one (Alg. 3) instead of being appended",
    "policy_std": "σ_p(s), the policy's uncertainty when it acted; NaN for a learner without one",
    "human_std": "σ_h(s, a), the human model's uncertainty at the action taken; NaN for a learner without one",
    "query_probability": "the active-learning probability c_a·σ_h + γ_c of asking (eq. 9); NaN where not defined",
    "policy_action": "the policy's own action, before the correction, in float64 as the learner computed it "
                     "(`actions` holds it as the environment received it)",
}


# ------------------------------------------------------------------------------------------ Minari
def require_minari() -> Any:
    """The ``minari`` module with its HDF5 back end, or a one-line ``CLIError`` saying what to install."""
    try:
        import h5py  # noqa: F401  (Minari's HDF5 back end)
        import minari
    except ImportError as exc:
        raise CLIError(f"Minari datasets need the optional extra: {INSTALL} (Minari {MINARI_VERSION} or newer, with "
                       f"its HDF5 back end; {exc.name or 'it'} is not installed)") from None
    from packaging.version import Version

    if Version(minari.__version__) < Version(MINARI_VERSION):
        raise CLIError(f"Minari {minari.__version__} is installed; gpc needs {MINARI_VERSION} or newer: {INSTALL}")
    return minari


def dataset_id(text: str) -> str:
    """``text`` if Minari takes it as a dataset id with a version, else a one-line ``CLIError``."""
    require_minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    expected = (f"--minari expects a Minari dataset id NAMESPACE/ENV/NAME-vN (letters, digits, '-' and '_', e.g. "
                f"gpc/pendulum/oracle-v0), got {text!r}")
    try:
        namespace, _, _ = parse_dataset_id(text)
    except ValueError:
        raise CLIError(expected) from None
    except TypeError:  # Minari's pattern leaves the version optional, its parser does not
        raise CLIError(f"{expected}: it has no version (-vN)") from None
    if namespace is not None and "" in namespace.split("/"):
        raise CLIError(f"{expected}: an empty namespace part")
    return text


def _datasets_root() -> Path:
    """Minari's datasets folder (``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``), as Minari finds it.

    Minari's own ``get_dataset_path`` creates the folder; a look-up that finds nothing should leave none.
    """
    return Path(os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")


@contextlib.contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """Minari's functions read and write under ``root`` within the block."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def _is_dataset(folder: Path) -> bool:
    return (folder / "data" / "metadata.json").is_file()


# ------------------------------------------------------------------------------------------ the options
@dataclass(frozen=True)
class ExportOptions(OptionGroup):
    """Which recordings, which dataset, where, and what Minari's metadata says of its authors."""

    title: ClassVar[str] = "the dataset"

    recordings: tuple[Path, ...] = option((), "recordings of `gpc teach` or `gpc study run`, or folders of them (every "
                                              ".rrd below, e.g. a participant's folder): one dataset",
                                          positional=True, type=Path, metavar="RECORDING.rrd|FOLDER")
    minari: str = option("", "the dataset's id, by Minari's rules: NAMESPACE/ENV/NAME-vN", metavar="ID",
                         required=True)
    out: Path | None = option(None, "the datasets folder it goes in (default: Minari's, MINARI_DATASETS_PATH or "
                                    "~/.minari/datasets)", type=Path, metavar="DIR")
    overwrite: bool = option(False, "replace an existing dataset of that id", action="store_true")
    author: str | None = option(None, "the dataset's author (Minari's metadata)", metavar="NAME")
    author_email: str | None = option(None, "the author's e-mail or other contact (Minari's metadata)", metavar="EMAIL")
    code_permalink: str | None = option(None, "a link to the code that made it (Minari's metadata)", metavar="URL")
    description: str | None = option(None, "what the dataset is (default: what it holds, in a sentence)",
                                     metavar="TEXT")
    json: bool = option(False, "print what was exported as JSON on stdout", action="store_true")


def add_export(sub: Any) -> None:
    """The ``export`` subcommand's arguments."""
    parser = sub.add_parser(
        "export", help="export recordings as a Minari dataset, with every correction",
        description="Write the sessions of recordings as one Minari dataset (HDF5): an episode per teaching "
                    "episode, with observations, actions, rewards, terminations and truncations, and per step in "
                    "infos the correction h, who gave it, the learning rate r, σ_p, σ_h and the policy's own "
                    "action. Rewards and ends come from re-stepping the environment from the recorded seeds, "
                    "checked against every recorded state; `gpc replay ID` rebuilds a session's policy from it.",
        epilog=f"Needs the optional extra: {INSTALL}.")
    field = {f.name: f for f in dataclasses.fields(ExportOptions)}["recordings"]
    parser.add_argument("recordings", nargs="+", type=Path, metavar=field.metadata["cli"]["metavar"],
                        help=field.metadata["cli"]["help"])
    ExportOptions.add_to(parser, only=[f.name for f in dataclasses.fields(ExportOptions) if f.name != "recordings"])


# ------------------------------------------------------------------------------------------ reading the runs
@dataclass
class _Run:
    """One recording's session, and the episodes made of it."""

    name: str
    path: Path
    log: Any
    header: dict
    learner_label: str
    repaired: bool = False
    episodes: list[dict] = dataclasses.field(default_factory=list)
    sources_from: str = ""
    unknown_sources: int = 0


def _inputs(paths: tuple[Path, ...]) -> list[tuple[Path, bool]]:
    """The recordings named and those found in the folders named: (path, named), each once, in order."""
    found: list[tuple[Path, bool]] = []
    seen: set[Path] = set()
    for path in paths:
        if path.is_dir():
            inside = sorted(path.rglob("*.rrd"))
            if not inside:
                raise CLIError(f"{path} is a folder without recordings (.rrd): name the recordings to export")
            items = [(p, False) for p in inside]
        elif path.exists():
            items = [(path, True)]
        else:
            raise CLIError(f"{path}: no such recording or folder (expected .rrd files written by `gpc teach`)")
        for item, named in items:
            key = item.resolve()
            if key not in seen:
                seen.add(key)
                found.append((item, named))
    return found


def _names(paths: list[Path]) -> list[str]:
    """Each recording's name in the dataset: its path below the folder they share (its file name if alone).

    Where every file has one name (a study's ``recording.rrd`` in each run's folder), its folder names it.
    """
    if len(paths) == 1:
        return [paths[0].name]
    resolved = [p.resolve() for p in paths]
    common = Path(os.path.commonpath([p.parent for p in resolved]))
    one_name = len({p.name for p in resolved}) == 1 and common not in {p.parent for p in resolved}
    return [str((p.parent if one_name else p).relative_to(common)) for p in resolved]


def _learner_kind(header: dict, path: Path) -> str:
    """The learner the session taught, also for a study's run, whose header names it by its blind label."""
    from gpc.registry import LEARNERS

    for name in (header.get("learner"), (header.get("session") or {}).get("learner")):
        if name in LEARNERS:
            return str(name)
    beside = path.parent / "run.json"  # a study's run keeps its learner beside the recording
    if beside.is_file():
        with contextlib.suppress(OSError, ValueError):
            name = json.loads(beside.read_text(encoding="utf-8")).get("learner")
            if name in LEARNERS:
                return str(name)
    raise CLIError(f"{path}: its learner {header.get('learner')!r} is not one of {', '.join(LEARNERS)} (and no "
                   "study run.json beside it names one)")


def _read_runs(paths: tuple[Path, ...]) -> tuple[list[_Run], list[str]]:
    """The sessions of the recordings (those found in folders without a session log are skipped and named)."""
    from gpc.app.replay import _read as read_recording

    inputs = _inputs(paths)
    runs, skipped = [], []
    for (path, named), name in zip(inputs, _names([p for p, _ in inputs]), strict=True):
        log, repaired = read_recording(path)
        if log is None or not len(log.steps):
            why = "holds no session log" if log is None else "holds no steps"
            if named:
                raise CLIError(f"{path} {why} (not recorded by `gpc teach`, or by a version before `gpc replay`): "
                               "there is nothing to export")
            skipped.append(f"{path} ({why})")
            continue
        header = dict(log.header)
        label = str(header.get("learner"))
        header["learner"] = _learner_kind(header, path)
        runs.append(_Run(name, path, log, header, label, repaired))
    if not runs:
        raise CLIError(f"none of {', '.join(str(p) for p in paths)} holds a session log: there is nothing to export")
    return runs, skipped


# ------------------------------------------------------------------------------------------ episodes
def _restep(run: _Run, env: Any) -> list[dict]:
    """Every episode of the run, re-stepped from its seed with the recorded actions.

    Returns per episode its rows of the log, seed, observations ``(T + 1, d)``, actions ``(T, k)`` in the
    environment's dtypes, rewards, terminations and truncations ``(T,)`` and how it ended.
    """
    header, log = run.header, run.log
    episodes, _, states, actions, _ = log.split()
    steps = np.asarray(log.steps)
    gaps = np.flatnonzero(np.diff(np.concatenate([[-1], steps])) != 1)
    if gaps.size:
        missing = int(steps[gaps[0] - 1]) + 1 if gaps[0] else 0
        raise CLIError(f"{run.path}: the session log has lost steps (from step {missing + 1} on): the recording is "
                       "incomplete and cannot be re-stepped; not exported")
    seed, role = int(header["seed"]), RESET_ROLES[bool(header.get("evaluation"))]
    obs_type, act_type = env.observation_space.dtype, env.action_space.dtype
    out = []
    for episode in dict.fromkeys(episodes.tolist()):
        rows = np.flatnonzero(episodes == episode)
        if rows[-1] - rows[0] + 1 != rows.size:
            raise CLIError(f"{run.path}: episode {episode + 1}'s steps are not consecutive in the session log; not "
                           "exported")
        reset_seed = episode_seed(seed, episode, role)
        observation, _ = env.reset(seed=reset_seed)
        observations, rewards, terminations, truncations = [np.asarray(observation)], [], [], []
        sent = actions[rows].astype(act_type)
        for t, row in enumerate(rows):
            if not np.array_equal(np.asarray(observations[-1], dtype=np.float64).ravel(), states[row]):
                raise CLIError(f"{run.path}: re-stepping {header.get('gym_id') or header['env']} from the recorded "
                               f"seed does not reach the recorded state (episode {episode + 1}, step {t + 1}): this "
                               "environment is not the session's (another version of gymnasium?); not exported")
            observation, reward, terminated, truncated, _ = env.step(sent[t])
            ended = bool(terminated or truncated)
            if ended and t + 1 < rows.size:
                raise CLIError(f"{run.path}: the environment ends episode {episode + 1} at step {t + 1}, the "
                               f"recording goes on to step {rows.size}: not the session's environment; not exported")
            observations.append(np.asarray(observation))
            rewards.append(float(reward))
            terminations.append(bool(terminated))
            truncations.append(bool(truncated))
        how = "terminated" if terminations[-1] else "truncated" if truncations[-1] else "session"
        # An episode the session ended (a step cap, the teacher, a budget, an interruption) was cut short: for
        # Minari a truncation.
        truncations[-1] = truncations[-1] or not terminations[-1]
        out.append({"episode": int(episode), "rows": rows, "seed": reset_seed, "teacher_seed":
                    episode_seed(seed, episode, 1), "ended": how,
                    "observations": np.asarray(observations, dtype=obs_type),
                    "actions": sent, "rewards": np.asarray(rewards, dtype=np.float64),
                    "terminations": np.asarray(terminations), "truncations": np.asarray(truncations)})
    _check_returns(run, out)
    return out


def _check_returns(run: _Run, episodes: list[dict]) -> None:
    """Every return the dashboard logged must be the re-stepped episode's (summed as the loop sums it)."""
    from viz.inspect import RecordingError, read_scalars

    if run.repaired:
        return
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            index, values = read_scalars(run.path, "curves/return", "episode")
    except RecordingError:
        return
    logged = {int(i): float(v[0]) for i, v in zip(index.tolist(), values, strict=True)}
    last = episodes[-1]["episode"]
    for episode in episodes:
        ret = _return(episode["rewards"])
        e = episode["episode"]
        # The last episode of a recording cut short may have lost rows that its return counted.
        if e in logged and logged[e] != ret and not (e == last and episode["ended"] == "session"):
            raise CLIError(f"{run.path}: re-stepped, episode {e + 1} returns {ret:.6g}, the recording says "
                           f"{logged[e]:.6g}: this environment is not the session's; not exported")


def _return(rewards: np.ndarray) -> float:
    """An episode's return, summed in order as the loop sums it (so that it is the same float)."""
    total = 0.0
    for reward in rewards.tolist():
        total += reward
    return total


def _rebuild(run: _Run, env: Any) -> tuple[list[Any], list[Any]]:
    """The session's learner replayed through the log: what it did (``Action``) and changed (``Update``) per step."""
    from gpc.app.replay import _session_learner as starting_learner
    from gpc.app.replay import replay_log

    log = dataclasses.replace(run.log, header=run.header)
    learner = starting_learner(log, env)
    actions: list[Any] = []
    updates: list[Any] = []
    result = replay_log(log, learner, check_actions=True,
                        observe=lambda action, update: (actions.append(action), updates.append(update)))
    if result["action_mismatches"]:
        raise CLIError(f"{run.path}: the rebuilt {run.header['learner']} learner acted otherwise than the session at "
                       f"{plural(result['action_mismatches'], 'step')}: the recording has lost steps or comes from "
                       "another version of gpc; not exported")
    return actions, updates


def _sources(run: _Run, h: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Who gave each correction ``(T, k)``: from the teacher's kind, or the dashboard's lines for a mixed teacher."""
    session = run.header.get("session") or {}
    name = str(session.get("teacher") or "")
    kind = TEACHERS.get(name)
    person, oracle = (kind.person, kind.oracle) if kind is not None else (name == "person", False)
    codes = np.where(h != 0, UNKNOWN_SOURCE, 0).astype(np.int8)
    if not h.any():
        run.sources_from = "no corrections"
        return codes
    if person != oracle:
        run.sources_from = f"the teacher ({name})"
        codes[h != 0] = SOURCES["person" if person else "oracle"]
        return codes
    run.sources_from = "not recorded"
    if not (person and oracle) or run.repaired:
        return codes
    from viz.inspect import RecordingError, read_texts

    index = {int(s): i for i, s in enumerate(steps.tolist())}
    matched = 0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # A line per corrected dimension in its own entity, "... [person] ..." (Rerun 0.47 layout) ...
            for j in range(h.shape[1]):
                times, texts = read_texts(run.path, f"events/feedback/a{j}", "step")
                for t, text in zip(times.tolist(), texts, strict=True):
                    row = index.get(int(t))
                    givers = re.findall(r"\[(\w+)\]", text)
                    if row is not None and h[row, j] != 0 and len(givers) == 1 and givers[0] in SOURCES:
                        codes[row, j] = SOURCES[givers[0]]
                        matched += 1
            # ... or one line per correction naming the givers in the order of the corrected dimensions (before).
            times, texts = read_texts(run.path, "events/feedback", "step") if not matched else ((), [])
    except RecordingError:
        return codes
    said = {int(t): re.findall(r"\[(\w+)\]", text) for t, text in zip(list(times), texts, strict=True)}
    for step, givers in said.items():
        row = index.get(step)
        if row is None:
            continue
        dims = np.flatnonzero(h[row])
        if len(givers) == dims.size and all(g in SOURCES for g in givers):
            codes[row, dims] = [SOURCES[g] for g in givers]
            matched += 1
    if matched:
        run.sources_from = "the dashboard's feedback lines"
    return codes


def _episodes(run: _Run, env: Any) -> list[dict]:
    """The run's episodes with their ``infos`` (T + 1 rows: row t + 1 is about step t)."""
    episodes = _restep(run, env)
    actions, updates = _rebuild(run, env)
    _, corrected, _, policy_actions, h = run.log.split()
    k = policy_actions.shape[1]
    sources = _sources(run, h, np.asarray(run.log.steps))
    nan = np.full(k, np.nan)
    per_step = {
        "step": np.asarray(run.log.steps, dtype=np.int64),
        "corrected": corrected.astype(bool),
        "h": h.astype(np.int8),
        "source": sources,
        "learning_rate": np.array([nan if u is None else u.rate for u in updates], dtype=np.float64),
        "target": np.array([nan if u is None else u.target for u in updates], dtype=np.float64),
        "replaced": np.array([np.zeros(k, bool) if u is None else u.replaced for u in updates], dtype=bool),
        "policy_std": np.array([a.policy_std for a in actions], dtype=np.float64),
        "human_std": np.array([a.human_std for a in actions], dtype=np.float64),
        "query_probability": np.array([a.query_probability for a in actions], dtype=np.float64),
        "policy_action": policy_actions.astype(np.float64),
    }
    first = {"step": -1, "corrected": False, "h": 0, "source": 0, "replaced": False}
    for episode in episodes:
        rows = episode.pop("rows")
        infos = {}
        for key, values in per_step.items():
            reset_row = np.full((1, *values.shape[1:]), first.get(key, np.nan), dtype=values.dtype)
            infos[key] = np.concatenate([reset_row, values[rows]])
        episode["infos"] = infos
        episode["corrections"] = int(per_step["corrected"][rows].sum())
        episode["return"] = _return(episode["rewards"])
    run.unknown_sources = int(np.count_nonzero(sources == UNKNOWN_SOURCE))
    return episodes


# ------------------------------------------------------------------------------------------ writing
def _episode_metadata(run: _Run, index: int, episode: dict) -> dict:
    """What Minari keeps beside an episode (HDF5 attributes: flat; ``session/KEY`` reads back as a dict)."""
    meta: dict[str, Any] = {"run": run.name, "run_index": index, "episode": episode["episode"],
                            "session_seed": int(run.header["seed"]), "teacher_seed": int(episode["teacher_seed"]),
                            "ended": episode["ended"], "return": episode["return"],
                            "corrections": episode["corrections"], "learner": run.header["learner"]}
    for key, value in (run.header.get("session") or {}).items():
        if isinstance(value, str | int | float | bool):
            meta[f"session/{key}"] = value
    return meta


def _run_metadata(run: _Run, ids: list[int]) -> dict:
    """A run in the dataset's ``gpc`` metadata: all ``gpc replay`` needs to rebuild its learner, and its teacher."""
    session = run.header.get("session") or {}
    kind = TEACHERS.get(str(session.get("teacher") or ""))
    return {
        "name": run.name, "recording": str(run.path), "learner": run.header["learner"],
        "learner_label": run.learner_label, "seed": int(run.header["seed"]), "episodes": ids,
        "steps": int(len(run.log.steps)), "corrections": int(run.log.corrections),
        "teacher": {"kind": session.get("teacher"), "described": describe_teacher(session),
                    "person": None if kind is None else kind.person, "oracle": None if kind is None else kind.oracle,
                    "sources_from": run.sources_from},
        "header": run.header,
        "initial_policy": base64.b64encode(run.log.initial_policy).decode("ascii"),
    }


def _describe(runs: list[_Run], spec: Any) -> str:
    learners = ", ".join(sorted({r.header["learner"] for r in runs}))
    teachers = ", ".join(sorted({describe_teacher(r.header.get("session") or {}) or "?" for r in runs}))
    episodes = sum(len(r.episodes) for r in runs)
    return (f"{plural(len(runs), 'teaching session')} of {learners} on {spec.name} ({spec.gym_id}) by {teachers}: "
            f"{plural(episodes, 'episode')}, {plural(sum(r.log.corrections for r in runs), 'corrected step')}. "
            "Each step's infos hold the correction h, who gave it, the learning rate r, σ_p, σ_h and the policy's "
            "own action (row t + 1 is about step t); the metadata key gpc holds the learners, their settings, the "
            "teachers and the seeds.")


def _write(options: ExportOptions, runs: list[_Run], env: Any, spec: Any, stage_root: Path) -> Path:
    """Write the dataset under ``stage_root`` (a hidden folder beside its place) with Minari's own functions."""
    from minari import create_dataset_from_buffers
    from minari.data_collector import EpisodeBuffer

    import gpc

    buffers, metadata, runs_meta = [], [], []
    for index, run in enumerate(runs):
        ids = list(range(len(buffers), len(buffers) + len(run.episodes)))
        for episode in run.episodes:
            buffers.append(EpisodeBuffer(
                id=len(buffers), seed=int(episode["seed"]), observations=episode["observations"],
                actions=episode["actions"], rewards=episode["rewards"], terminations=episode["terminations"],
                truncations=episode["truncations"], infos=episode["infos"]))
            metadata.append(_episode_metadata(run, index, episode))
        runs_meta.append(_run_metadata(run, ids))
    learners = sorted({r.header["learner"] for r in runs})
    with _minari_root(stage_root), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari's advice on the metadata left out (author, eval_env, ...)
        dataset = create_dataset_from_buffers(
            options.minari, buffers, env=env, algorithm_name=", ".join(learners), author=options.author,
            author_email=options.author_email, code_permalink=options.code_permalink,
            description=options.description or _describe(runs, spec), data_format="hdf5")
        dataset.storage.update_episode_metadata(metadata, range(len(buffers)))
        dataset.storage.update_metadata({"gpc": {
            "format": "gpc-minari", "format_version": DATASET_FORMAT, "gpc_version": gpc.__version__,
            "env": spec.name, "gym_id": spec.gym_id, "infos": INFOS, "source_codes": {
                str(code): who or "nobody" for who, code in SOURCES.items()} | {str(UNKNOWN_SOURCE): "not recorded"},
            "infos_rows": "row t + 1 is about step t (actions[t]), as Minari's DataCollector stores env.step's info; "
                          "row 0 is the reset",
            "runs": runs_meta}})
    return stage_root / options.minari


def _swap_in(staged: Path, target: Path) -> None:
    """Rename the staged dataset into place; an old one (``--overwrite``) is removed only once the new one is in."""
    blocked = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, blocked)  # no dataset-less moment cut short by a signal
    try:
        if target.exists():
            old = target.with_name(f".{target.name}.replaced-{os.getpid()}")
            os.rename(target, old)
            try:
                os.rename(staged, target)
            except OSError:
                os.rename(old, target)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(staged, target)
    except OSError as exc:
        raise CLIError(f"could not put the dataset in place at {target}: {exc.strerror or exc}") from exc
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _namespaces(stage_root: Path, root: Path, dataset: str) -> None:
    """Minari's namespace files (``namespace_metadata.json``) for the dataset's namespaces that have none yet."""
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import NAMESPACE_METADATA_FILENAME

    namespace = parse_dataset_id(dataset)[0]
    parts = namespace.split("/") if namespace else []
    for depth in range(1, len(parts) + 1):
        level = Path(*parts[:depth])
        made, there = stage_root / level / NAMESPACE_METADATA_FILENAME, root / level / NAMESPACE_METADATA_FILENAME
        if made.is_file() and not there.exists():
            shutil.copyfile(made, there)


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM ends the export as Ctrl-C does: what was staged is removed on the way out."""

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _remove_empty(folders: list[Path]) -> None:
    """Remove the folders this export created, deepest first, where they are (still) empty."""
    for folder in folders:
        with contextlib.suppress(OSError):
            folder.rmdir()


def _check_target(target: Path, dataset: str, overwrite: bool) -> None:
    if target.exists() and not overwrite:
        raise CLIError(f"the Minari dataset {dataset} exists ({target}): pass --overwrite to replace it, or choose "
                       "another name or version")
    if target.exists() and not _is_dataset(target):
        raise CLIError(f"{target} exists and is not a Minari dataset: not replacing it; choose another id or --out")


def cmd_export(args: argparse.Namespace) -> int:
    """``gpc export``: read and check every recording, then write the dataset beside its place and rename it in."""
    options = ExportOptions.from_args(args)
    ignore_file_size_signal()
    require_minari()
    dataset = dataset_id(options.minari)
    # Absolute: Minari's size count of a dataset fails on a relative path.
    root = (options.out if options.out is not None else _datasets_root()).absolute()
    target = root / dataset
    _check_target(target, dataset, options.overwrite)
    runs, skipped = _read_runs(options.recordings)
    with contextlib.ExitStack() as stack:
        spec, env = resolve_env(runs[0].header.get("gym_id") or runs[0].header["env"])
        stack.callback(env.close)
        for run in runs:
            if (run.header.get("gym_id"), run.header.get("env")) != (runs[0].header.get("gym_id"),
                                                                       runs[0].header.get("env")):
                raise CLIError(f"{run.path} is a session on {run.header.get('env')}, {runs[0].path} on "
                               f"{runs[0].header.get('env')}: a dataset holds one environment; export them apart")
            run.episodes = _episodes(run, env)
        steps = sum(len(r.log.steps) for r in runs)
        created = [p for p in [target.parent, *target.parent.parents] if not p.exists()]
        stack.callback(_remove_empty, created)  # last out: after the lock and the staged copy are gone
        check_output(target.with_name(f".{target.name}.partial"), f"the dataset {dataset}", overwrite=False,
                     flag="--minari", need_bytes=1_000_000 + steps * 64 * (env.observation_space.shape[0] + 12 *
                                                                           env.action_space.shape[0]))
        stack.enter_context(OutputLock([target]))
        stack.enter_context(_terminate_as_interrupt())
        _check_target(target, dataset, options.overwrite)  # again, now that no other export can write it
        try:
            stage_root = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=target.parent))
        except OSError as exc:
            raise CLIError(f"cannot write the dataset {dataset} in {target.parent}: {exc.strerror or exc}") from exc
        stack.callback(shutil.rmtree, stage_root, ignore_errors=True)
        try:
            staged = _write(options, runs, env, spec, stage_root)
        except OSError as exc:
            raise CLIError(f"could not write the dataset {dataset}: {exc.strerror or exc}") from exc
        _swap_in(staged, target)
        _namespaces(stage_root, root, dataset)
    _report(options, runs, skipped, dataset, target, root)
    return 0


def _report(options: ExportOptions, runs: list[_Run], skipped: list[str], dataset: str, target: Path,
            root: Path) -> None:
    episodes = sum(len(r.episodes) for r in runs)
    steps = sum(len(r.log.steps) for r in runs)
    corrections = sum(r.log.corrections for r in runs)
    if options.json:
        print(json.dumps({"dataset_id": dataset, "path": str(target), "episodes": episodes, "steps": steps,
                          "corrections": corrections, "skipped": skipped,
                          "runs": [{"name": r.name, "recording": str(r.path), "learner": r.header["learner"],
                                    "episodes": len(r.episodes), "steps": len(r.log.steps),
                                    "corrections": r.log.corrections, "sources": r.sources_from} for r in runs]}))
    for line in skipped:
        print(f"gpc: skipped {line}", file=sys.stderr)
    for run in runs:
        if run.unknown_sources:
            print(f"gpc: note: {run.path} does not say who gave {plural(run.unknown_sources, 'correction')} "
                  "(source -1 in their infos)", file=sys.stderr)
    where = "" if options.out is None else f" (with MINARI_DATASETS_PATH={root})"
    choose = f" --run {runs[0].name}" if len(runs) > 1 else ""
    print(f"exported {plural(len(runs), 'session')} ({plural(episodes, 'episode')}, {plural(steps, 'step')}, "
          f"{plural(corrections, 'corrected step')}) to the Minari dataset {dataset} at {target}: load it with "
          f"minari.load_dataset({dataset!r}){where}; rebuild a session's policy with `gpc replay "
          f"{dataset if options.out is None else target}{choose} --policy-out P.npz`", file=sys.stderr)


# ------------------------------------------------------------------------------------------ reading back
_ID_LIKE = re.compile(r"^[-\w/]+-v\d+$")


def dataset_source(path: Path) -> Path | str | None:
    """What ``gpc replay`` was given, if it is a dataset: its folder, or its id; None for a recording."""
    if path.is_dir():
        return path
    if path.exists() or path.suffix == ".rrd":
        return None
    text = str(path)
    try:
        from minari.dataset.minari_dataset import DATASET_ID_RE
    except ImportError:
        return text if _ID_LIKE.match(text) else None
    match = DATASET_ID_RE.fullmatch(text)
    return text if match and match.group("version") else None  # "name" alone is more likely a mistyped file


def _open_dataset(source: Path | str) -> Any:
    """The Minari dataset at a folder, or of an id in Minari's datasets folder; a ``CLIError`` if none."""
    minari = require_minari()
    if isinstance(source, Path):
        data = source / "data" if _is_dataset(source) else source
        if not (data / "metadata.json").is_file():
            raise CLIError(f"{source} is a folder but not a Minari dataset (no data/metadata.json in it)")
        try:
            return minari.MinariDataset(data)
        except (ValueError, OSError, KeyError) as exc:
            raise CLIError(f"{source}: the Minari dataset cannot be read ({exc})") from exc
    if not _is_dataset(_datasets_root() / source):
        raise CLIError(f"no Minari dataset {source} in {_datasets_root()} (Minari's datasets folder; set "
                       "MINARI_DATASETS_PATH, or give the dataset's folder)")
    try:
        return minari.load_dataset(source)
    except FileNotFoundError:
        raise CLIError(f"no Minari dataset {source} in {_datasets_root()}") from None
    except (ValueError, OSError, KeyError) as exc:
        raise CLIError(f"the Minari dataset {source} cannot be read ({exc})") from exc


def read_dataset_log(source: Path | str, run: str | None = None) -> Any:
    """A session log (``viz.replaylog.SessionLog``) made from a dataset of ``gpc export``: one of its runs.

    Args:
        source: the dataset's folder or id (``dataset_source``).
        run: the run's name; may be left out when the dataset holds one.
    """
    from viz.replaylog import SessionLog

    dataset = _open_dataset(source)
    meta = dataset.storage.metadata.get("gpc")
    if not isinstance(meta, dict) or "runs" not in meta:
        raise CLIError(f"{source} is a Minari dataset that `gpc export` did not write: it holds no corrections to "
                       "replay")
    if int(meta.get("format_version", 0)) > DATASET_FORMAT:
        raise CLIError(f"{source} was exported by a newer gpc ({meta.get('gpc_version')}); update gpc to replay it")
    runs = meta["runs"]
    names = [r["name"] for r in runs]
    if run is None and len(runs) > 1:
        raise CLIError(f"{source} holds {plural(len(runs), 'session')}: choose one with --run NAME "
                       f"({', '.join(names)})")
    if run is not None and run not in names:
        raise CLIError(f"{source} has no run {run!r}: its runs are {', '.join(names)}")
    chosen = runs[0] if run is None else runs[names.index(run)]
    index = runs.index(chosen)
    ids = dataset.episode_indices
    metas = list(dataset.storage.get_episode_metadata(ids))
    mine = [int(i) for i, m in zip(ids.tolist(), metas, strict=True) if int(m.get("run_index", -1)) == index]
    episode_of = {int(i): int(m["episode"]) for i, m in zip(ids.tolist(), metas, strict=True)}
    steps, rows = [], []
    for episode in dataset.iterate_episodes(mine):
        infos = episode.infos
        states = np.asarray(episode.observations, dtype=np.float64)[:-1].reshape(len(episode), -1)
        count = len(episode)
        rows.append(np.column_stack([np.full(count, episode_of[int(episode.id)], dtype=np.float64),
                                     np.asarray(infos["corrected"][1:], dtype=np.float64), states,
                                     np.asarray(infos["policy_action"][1:], dtype=np.float64).reshape(count, -1),
                                     np.asarray(infos["h"][1:], dtype=np.float64).reshape(count, -1)]))
        steps.append(np.asarray(infos["step"][1:], dtype=np.int64))
    header = chosen["header"]
    width = 2 + int(header["observation_dim"]) + 2 * len(header["action_low"])
    return SessionLog(header=header, initial_policy=base64.b64decode(chosen.get("initial_policy") or ""),
                      steps=np.concatenate(steps) if steps else np.zeros(0, dtype=np.int64),
                      rows=np.concatenate(rows) if rows else np.zeros((0, width)))
