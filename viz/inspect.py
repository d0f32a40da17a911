"""Read a session's recording back: what ``gpc inspect`` prints, and what the tests check."""

from __future__ import annotations

import json
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from viz.replaylog import PROPERTY, STEPS_ENTITY, SessionLog, read_log

__all__ = ["RecordingError", "read_scalars", "read_session", "repair_hint", "summarize", "verify_recording"]

_MAGIC = b"RRF2"


class RecordingError(ValueError):
    """A file that is not a readable Rerun recording."""


def _reader(path: Path):
    from rerun.chunk import RrdReader

    if not path.is_file():
        raise RecordingError(f"{path}: no such recording (expected an .rrd file written by `gpc teach`)")
    with path.open("rb") as fh:
        head = fh.read(4)
    if head != _MAGIC:
        raise RecordingError(f"{path}: not a Rerun recording (an .rrd file starts with {_MAGIC!r}, this one with "
                             f"{head!r})")
    if path.stat().st_size < 16:
        raise RecordingError(f"{path}: the recording is truncated ({path.stat().st_size} bytes); {_repair_hint(path)}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = RrdReader(str(path))
        except (RuntimeError, ValueError, OSError) as exc:
            raise RecordingError(f"{path}: the recording is truncated or damaged ({_first_line(exc)}); "
                                 f"{_repair_hint(path)}") from exc
    footerless = any("no footer" in str(w.message) for w in caught)
    return reader, footerless


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:200] if text else type(exc).__name__


def repair_hint(path: Path) -> str:
    """How to repair a damaged recording into a new file (never over the original)."""
    return _repair_hint(path)


def _repair_hint(path: Path) -> str:
    fixed = path.with_name(path.stem + "-repaired.rrd")
    return f"repair it with `rerun rrd optimize {path} -o {fixed}`"


def _chunks(path: Path):
    reader, footerless = _reader(path)
    try:
        yield from reader.stream()
    except (RuntimeError, ValueError, OSError) as exc:
        raise RecordingError(f"{path}: the recording is truncated or damaged ({_first_line(exc)}); "
                             f"{_repair_hint(path)}") from exc
    if footerless:
        # Everything was readable, but the writer never closed the file (the process was killed).
        warnings.warn(f"{path}: the recording has no footer (its process did not close it); {_repair_hint(path)}",
                      stacklevel=3)


def read_scalars(path: str | Path, entity: str, timeline: str = "episode") -> tuple[np.ndarray, np.ndarray]:
    """The values of a scalar series and its times on ``timeline``, sorted by time: ``(T,)`` and ``(T, k)``."""
    path = Path(path)
    entity = "/" + entity.lstrip("/")
    times: list[int] = []
    values: list[list[float]] = []
    for chunk in _chunks(path):
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        if timeline not in batch.schema.names:
            raise RecordingError(f"{path}: {entity} has no {timeline!r} timeline: not a recording of `gpc teach` "
                                 "(or of another version)")
        times.extend(batch.column(timeline).to_pylist())
        values.extend(batch.column("Scalars:scalars").to_pylist())
    order = np.argsort(np.asarray(times), kind="stable")
    t = np.asarray(times)[order] if times else np.empty(0, dtype=int)
    width = max((len(v) for v in values), default=1)
    v = np.array([values[i] + [np.nan] * (width - len(values[i])) for i in order], dtype=np.float64)
    return t, v.reshape(len(t), width)


def summarize(path: str | Path) -> dict:
    """Episodes, returns, corrections, dictionary size, entities (archetypes, rows) and timelines."""
    path = Path(path)
    rows: dict[str, int] = defaultdict(int)
    archetypes: dict[str, set[str]] = defaultdict(set)
    timelines: set[str] = set()
    returns: dict[int, float] = {}
    corrections: dict[int, float] = {}
    dictionary: list[tuple[int, float]] = []
    feedback_events = 0
    reader, _ = _reader(path)
    try:
        has_blueprint = bool(reader.blueprints())
    except (RuntimeError, ValueError, OSError) as exc:
        raise RecordingError(f"{path}: the recording is truncated or damaged ({_first_line(exc)}); "
                             f"{_repair_hint(path)}") from exc
    header: dict | None = None
    for chunk in _chunks(path):
        entity = chunk.entity_path
        if entity == f"/__properties/{PROPERTY}":
            batch = chunk.to_record_batch()
            if "header" in batch.schema.names:
                header = json.loads(batch.column("header").to_pylist()[-1][0])
        if entity.startswith("/__"):
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        for name in names:
            if ":" in name:
                archetypes[entity].add(name.split(":", 1)[0])
        timelines.update(chunk.timeline_names)
        rows[entity] += chunk.num_rows
        if chunk.is_static or ("Scalars:scalars" not in names and entity != "/events/feedback"):
            continue
        if entity == "/events/feedback":
            feedback_events += chunk.num_rows
            continue
        values = batch.column("Scalars:scalars").to_pylist()
        if entity in ("/curves/return", "/curves/corrections") and "episode" not in names:
            continue  # another application's series of that name, without our timeline
        if entity == "/curves/dictionary_size" and "step" not in names:
            continue
        if entity == "/curves/return":
            returns.update(zip(batch.column("episode").to_pylist(), (v[0] for v in values), strict=True))
        elif entity == "/curves/corrections":
            corrections.update(zip(batch.column("episode").to_pylist(), (sum(v) for v in values), strict=True))
        elif entity == "/curves/dictionary_size":
            dictionary.extend(zip(batch.column("step").to_pylist(), (v[0] for v in values), strict=True))
    timelines.discard("log_time")
    episodes = sorted(returns)
    scalar_series = sorted(e for e, a in archetypes.items() if "Scalars" in a)
    return {
        "path": str(path),
        "bytes": path.stat().st_size,
        "episodes": len(episodes),
        "returns": [returns[e] for e in episodes],
        "corrections": int(sum(corrections.values())),
        "feedback_events": feedback_events,
        "dictionary_size": int(max(dictionary)[1]) if dictionary else 0,
        "timelines": sorted(timelines),
        "has_blueprint": has_blueprint,
        "entities": {e: {"archetypes": sorted(archetypes[e]), "rows": rows[e]} for e in sorted(rows)},
        "kind": _kind(rows, scalar_series, episodes),
        "scalar_series": len(scalar_series),
        "session_log": f"/{STEPS_ENTITY}" in rows,
        "session": None if header is None else {
            "env": header.get("env"), "learner": header.get("learner"), "seed": header.get("seed"),
            "episodes_planned": header.get("episodes"), "evaluation": header.get("evaluation", False),
            "settings": header.get("config"), **header.get("session", {})},
    }


def _kind(rows: dict[str, int], scalar_series: list[str], episodes: list[int]) -> str:
    """What the recording is: a session of `gpc teach`, the curves of `gpc reproduce`, or something else."""
    if "/curves/return" in rows and episodes:
        return "session"
    if any(e.startswith("/curves/") for e in rows) and "/curves/return" not in rows and scalar_series:
        return "curves"
    if not rows:
        return "empty"
    return "session" if any(e.startswith(("/maps/", "/env/", "/curves/")) for e in rows) else "foreign"


def read_session(path: str | Path) -> SessionLog | None:
    """The session log a recording holds (``viz.replaylog``), or None; ``RecordingError`` if unreadable."""
    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_log(_chunks(path))


def verify_recording(path: str | Path, steps: int | None = None) -> str:
    """Whether a recording is whole: "" if so, else what is wrong with it, in one line.

    Whole means readable to its end, closed by its writer (the footer Rerun writes when a stream is closed), and,
    given ``steps``, holding that many steps of the session log. The one test of "recording saved": a command
    says it only of a recording that passes (also for what a Rerun upgrade changes in the format).

    Args:
        path: the ``.rrd`` file.
        steps: the steps the session took (its log must hold every one), or None.
    """
    path = Path(path)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            log = read_log(_chunks(path))
    except RecordingError as exc:
        return str(exc)
    if any("no footer" in str(w.message) for w in caught):
        return f"{path}: the recording was not closed (no footer); {_repair_hint(path)}"
    if steps is not None:
        held = 0 if log is None else int(len(log.steps))
        if held < steps:
            return f"{path}: the recording holds {held} of the session's {steps} steps"
    return ""
