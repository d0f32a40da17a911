"""Read a session's recording back: what ``gpc inspect`` prints, and what the tests check.

A recording of another Rerun version is read as ``viz.versions.readable`` says: as it is, or through a migrated
copy; the summary says which (``summary["rerun"]``).
"""

from __future__ import annotations

import json
import os
import sys
import warnings
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from viz.replaylog import PROPERTY, STEPS_ENTITY, SessionLog, read_log
from viz.versions import Compatibility, MigrationError, readable

__all__ = ["CURVES_PROPERTY", "RecordingError", "describe_curves", "describe_rerun", "read_blueprint",
           "read_component", "read_components", "read_scalars", "read_session", "read_texts", "repair_hint",
           "summarize", "verify_recording"]

_MAGIC = b"RRF2"
CURVES_PROPERTY = "gpc_curves"
"""The recording property of a ``curves.rrd`` (``viz.curves``): what made it, and with which versions."""


class RecordingError(ValueError):
    """A file that is not a readable Rerun recording."""


def _reader(path: Path) -> tuple[Any, bool, Compatibility]:
    """A ``rerun.chunk.RrdReader`` on the file to read for ``path``, whether it lacks a footer, and its versions."""
    if "rerun" not in sys.modules:
        # Rerun logs a truncated file's last message at warning level, in colour, before gpc's own one-line
        # warning says what it means and how to repair it; its errors still show.
        os.environ.setdefault("RUST_LOG", "error")
    from rerun.chunk import RrdReader

    if not path.is_file():
        raise RecordingError(f"{path}: no such recording (expected an .rrd file written by `gpc teach`)")
    with path.open("rb") as fh:
        head = fh.read(4)
    if head in (b"RRF0", b"RRF1"):
        raise RecordingError(f"{path}: a recording of a Rerun before 0.23, which no later Rerun reads or migrates: "
                             "open it with the rerun-sdk that made it")
    if head != _MAGIC:
        raise RecordingError(f"{path}: not a Rerun recording (an .rrd file starts with {_MAGIC!r}, this one with "
                             f"{head!r})")
    if path.stat().st_size < 16:
        raise RecordingError(f"{path}: the recording is truncated ({path.stat().st_size} bytes); {_repair_hint(path)}")
    try:
        source, compat = readable(path)
    except MigrationError as exc:  # an older version's file, or a damaged one whose header says so
        raise RecordingError(f"{exc}; if it is damaged instead, {_repair_hint(path)}") from exc
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = RrdReader(str(source))
        except (RuntimeError, ValueError, OSError) as exc:
            raise RecordingError(f"{path}: the recording is truncated or damaged ({_first_line(exc)}); "
                                 f"{_repair_hint(path)}") from exc
    footerless = any("no footer" in str(w.message) for w in caught)
    return reader, footerless, compat


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:200] if text else type(exc).__name__


def repair_hint(path: Path) -> str:
    """How to repair a damaged recording into a new file (never over the original)."""
    return _repair_hint(path)


def _repair_hint(path: Path) -> str:
    fixed = path.with_name(path.stem + "-repaired.rrd")
    return f"repair it with `rerun rrd optimize {path} -o {fixed}`"


def _stream(path: Path, reader: Any, footerless: bool, store: Any = None) -> Iterator[Any]:
    try:
        yield from reader.stream(store=store)
    except (RuntimeError, ValueError, OSError) as exc:
        raise RecordingError(f"{path}: the recording is truncated or damaged ({_first_line(exc)}); "
                             f"{_repair_hint(path)}") from exc
    if footerless:
        # Everything was readable, but the writer never closed the file (the process was killed): Rerun reads up
        # to its last complete message.
        warnings.warn(f"{path}: the recording has no footer (its process did not close it); {_repair_hint(path)}",
                      stacklevel=3)


def _chunks(path: Path) -> Iterator[Any]:
    reader, footerless, _ = _reader(path)
    yield from _stream(path, reader, footerless)


def read_component(path: str | Path, entity: str, column: str, timeline: str = "step",
                   static: bool = False) -> tuple[list, list]:
    """Every logged value of one component, with its time on ``timeline``, in file order.

    Args:
        path: the recording.
        entity: the entity path, e.g. "maps/trajectory".
        column: the component's column, e.g. "LineStrips2D:strips".
        timeline: the timeline whose times are returned (None for static rows).
        static: read the static rows instead of the temporal ones.

    Returns:
        (times, values) as Python lists (one entry per row).
    """
    path = Path(path)
    entity = "/" + entity.lstrip("/")
    times: list = []
    values: list = []
    for chunk in _chunks(path):
        if chunk.entity_path != entity or chunk.is_static != static:
            continue
        batch = chunk.to_record_batch()
        if column not in batch.schema.names:
            continue
        values.extend(batch.column(column).to_pylist())
        times.extend(batch.column(timeline).to_pylist() if not static and timeline in batch.schema.names
                     else [None] * batch.num_rows)
    return times, values


def read_components(path: str | Path, column: str, timeline: str = "step",
                    static: bool = False) -> dict[str, tuple[list, list]]:
    """``read_component`` for every entity that has the component, in one pass: entity → (times, values)."""
    path = Path(path)
    out: dict[str, tuple[list, list]] = {}
    for chunk in _chunks(path):
        if chunk.is_static != static or chunk.entity_path.startswith("/__"):
            continue
        batch = chunk.to_record_batch()
        if column not in batch.schema.names:
            continue
        times, values = out.setdefault(chunk.entity_path, ([], []))
        values.extend(batch.column(column).to_pylist())
        times.extend(batch.column(timeline).to_pylist() if not static and timeline in batch.schema.names
                     else [None] * batch.num_rows)
    return out


def read_blueprint(path: str | Path) -> dict[str, dict[str, Any]]:
    """The recording's stored blueprint: entity path → column → its last value (empty if it has none).

    A value of one element is given as that element ("ViewBlueprint:display_name" → the view's title).
    """
    path = Path(path)
    reader, footerless, _ = _reader(path)
    stores = reader.blueprints()
    out: dict[str, dict[str, Any]] = defaultdict(dict)
    if not stores:
        return {}
    for chunk in _stream(path, reader, footerless, store=stores[0]):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                column = batch.column(name).to_pylist()
                if column:
                    value = column[-1]
                    out[chunk.entity_path][name] = value[0] if isinstance(value, list) and len(value) == 1 else value
    return dict(out)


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


def read_texts(path: str | Path, entity: str, timeline: str = "step") -> tuple[np.ndarray, list[str]]:
    """The lines of a text log (``rr.TextLog``) and their times on ``timeline``, sorted by time: ``(T,)`` and T."""
    path = Path(path)
    entity = "/" + entity.lstrip("/")
    times: list[int] = []
    texts: list[str] = []
    for chunk in _chunks(path):
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "TextLog:text" not in batch.schema.names or timeline not in batch.schema.names:
            continue
        times.extend(batch.column(timeline).to_pylist())
        texts.extend(value[0] if value else "" for value in batch.column("TextLog:text").to_pylist())
    order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
    return np.asarray(times, dtype=np.int64)[order], [texts[i] for i in order]


def summarize(path: str | Path) -> dict:
    """Episodes, returns, corrections, dictionary size, entities (archetypes, rows), timelines, versions."""
    path = Path(path)
    rows: dict[str, int] = defaultdict(int)
    archetypes: dict[str, set[str]] = defaultdict(set)
    timelines: set[str] = set()
    returns: dict[int, float] = {}
    corrections: dict[int, float] = {}
    dictionary: list[tuple[int, float]] = []
    credit: list[tuple[int, float]] = []
    feedback_events = 0
    reader, footerless, compat = _reader(path)
    try:
        has_blueprint = bool(reader.blueprints())
    except (RuntimeError, ValueError, OSError) as exc:
        raise RecordingError(f"{path}: the recording is truncated or damaged ({_first_line(exc)}); "
                             f"{_repair_hint(path)}") from exc
    header: dict | None = None
    curves: dict | None = None
    for chunk in _stream(path, reader, footerless):
        entity = chunk.entity_path
        if entity in (f"/__properties/{PROPERTY}", f"/__properties/{CURVES_PROPERTY}"):
            batch = chunk.to_record_batch()
            if "header" in batch.schema.names:
                value = json.loads(batch.column("header").to_pylist()[-1][0])
                if entity.endswith(PROPERTY):
                    header = value
                else:
                    curves = value
        if entity.startswith("/__"):
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        for name in names:
            if ":" in name:
                archetypes[entity].add(name.split(":", 1)[0])
        timelines.update(chunk.timeline_names)
        rows[entity] += chunk.num_rows
        # One row per correction and action dimension (/events/feedback/aJ; before, one per correction).
        events = entity == "/events/feedback" or entity.startswith("/events/feedback/")
        if chunk.is_static or ("Scalars:scalars" not in names and not events):
            continue
        if events:
            feedback_events += chunk.num_rows if "TextLog:text" in names else 0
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
        elif entity == "/curves/credit_delay" and "step" in names:
            credit.extend(zip(batch.column("step").to_pylist(), (v[0] for v in values), strict=True))
    timelines.discard("log_time")
    episodes = sorted(returns)
    scalar_series = sorted(e for e, a in archetypes.items() if "Scalars" in a)
    made = (header or curves or {}).get("rerun_version")
    return {
        "path": str(path),
        "bytes": path.stat().st_size,
        "episodes": len(episodes),
        "returns": [returns[e] for e in episodes],
        "corrections": int(sum(corrections.values())),
        "feedback_events": feedback_events,
        "dictionary_size": int(max(dictionary)[1]) if dictionary else 0,
        # [step, steps back] of every correction a learner with credit assignment applied (none without).
        "credit_delay": [[int(t), float(v)] for t, v in sorted(credit)],
        "timelines": sorted(timelines),
        "has_blueprint": has_blueprint,
        "entities": {e: {"archetypes": sorted(archetypes[e]), "rows": rows[e]} for e in sorted(rows)},
        "kind": _kind(rows, scalar_series, episodes),
        "scalar_series": len(scalar_series),
        "session_log": f"/{STEPS_ENTITY}" in rows,
        # From the file's stream header; "sdk_in_header" is what gpc's own header says (recordings of gpc with
        # rerun-sdk 0.47 and later).
        "rerun": {**compat.as_dict(), "sdk_in_header": made},
        "curves": curves,
        "session": None if header is None else {
            "env": header.get("env"), "learner": header.get("learner"), "seed": header.get("seed"),
            "episodes_planned": header.get("episodes"), "evaluation": header.get("evaluation", False),
            "settings": header.get("config"), **header.get("session", {})},
    }


def _kind(rows: dict[str, int], scalar_series: list[str], episodes: list[int]) -> str:
    """What the recording is: a session of `gpc teach`, the curves of a sweep or study, or something else."""
    if "/curves/return" in rows and episodes:
        return "session"
    if any(e.startswith("/curves/") for e in rows) and "/curves/return" not in rows and scalar_series:
        return "curves"
    if not rows:
        return "empty"
    return "session" if any(e.startswith(("/maps/", "/env/", "/curves/")) for e in rows) else "foreign"


def describe_curves(summary: dict) -> str:
    """One line about a ``curves.rrd``: what made it, from its property (older files: `gpc reproduce`'s)."""
    curves = summary.get("curves") or {}
    title = curves.get("title") or "the curves of `gpc reproduce`"
    return (f"{title}: {summary['scalar_series']} series (mean and band per plot and cell); open it in the "
            "viewer")


def describe_rerun(summary: dict) -> str:
    """One line: the Rerun version that made the recording, and what reading it with this one took."""
    rerun = summary.get("rerun") or {}
    if rerun.get("note"):
        return rerun["note"]
    return f"made with Rerun {rerun.get('made_with') or 'of unknown version'}"


def read_session(path: str | Path) -> SessionLog | None:
    """The session log a recording holds (``viz.replaylog``), or None; ``RecordingError`` if unreadable.

    ``SessionLog.notes`` says what was done to read it, when it was made with another Rerun version.
    """
    path = Path(path)
    reader, footerless, compat = _reader(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = read_log(_stream(path, reader, footerless))
    if log is not None and compat.note:
        log.notes.append(compat.note)
    return log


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
