"""The recording as a complete log of a session: what ``gpc replay`` needs to rebuild the learner.

``ReplayLog`` is an observer that logs, into the same stream as the dashboard:

- once, as a static recording property (``/__properties/gpc_session``): the learner's kind, its config,
  the environment, the dimensions and bounds, the session's seed and episode count, the rerun-sdk version that
  wrote it, and, when the session continued a saved learner (``--policy-in``), that learner's policy file itself;
- every step, in order, on the ``step`` timeline of the entity ``replay/steps``: one row
  ``[episode, corrected, state (d), action (k), h (k)]`` in float64 (states, actions and feedback exactly as
  the learner received them).

Rows are sent in small batches (at once after a correction, at every episode's end, and every 64 steps),
so a recording cut short keeps every correction that its writer had flushed. ``read_log`` reads both back.
Every step is kept, not only the corrections, because a learner with credit assignment learns from the
states it acted on too.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from gpc.loop import EpisodeRecord, History, Observer, SessionInfo, StepEvent

__all__ = ["LOG_FORMAT", "PROPERTY", "STEPS_ENTITY", "ReplayLog", "SessionLog", "read_log"]

LOG_FORMAT = 1
PROPERTY = "gpc_session"
STEPS_ENTITY = "replay/steps"


class ReplayLog(Observer):
    """Logs what rebuilds the learner into ``rec`` (a ``rerun.RecordingStream``).

    Args:
        rec: the stream (the dashboard's).
        spec: the environment's ``EnvSpec``.
        batch: the most steps held before they are sent.
        corrections: the most corrections held before they are sent. Each message has a fixed cost that
            would be a large share of a fast session's logging; what is held is sent at every episode's end
            and when the session ends, however it ends (the worker closes the recording when the loop dies).
        session: what the command line made of the session (preset, teacher, γ, e, ...), kept in the header
            for whoever opens the recording later (``gpc inspect`` shows it).
        initial_policy: the taught learner's policy file as the session starts, written before (by a process
            whose copy of the learner follows shared factors, which may have changed already); None: saved here.
    """

    def __init__(self, rec: Any, spec: Any, batch: int = 256, corrections: int = 5,
                 session: dict | None = None, initial_policy: Path | None = None) -> None:
        self.rec = rec
        self.spec = spec
        self.initial_policy = initial_policy
        self.session = dict(session or {})
        self.batch = int(batch)
        self.corrections = int(corrections)
        self._held_corrections = 0
        self._rows: list[np.ndarray] = []
        self._steps: list[int] = []

    def on_session_start(self, info: SessionInfo) -> None:
        """The session's header, with the initial learner's policy file when it had been taught before."""
        import rerun as rr

        learner = info.learner
        header = {
            # A study's learner is shown under a neutral name; the log keeps the one `gpc replay` builds.
            "format": "gpc-session-log", "format_version": LOG_FORMAT,
            "learner": getattr(learner, "registry_name", None) or learner.name,
            "config": dataclasses.asdict(learner.config), "env": self.spec.name, "gym_id": self.spec.gym_id,
            "env_id": getattr(learner, "env_id", ""), "observation_dim": int(learner.observation_dim),
            "action_low": learner.action_low.tolist(), "action_high": learner.action_high.tolist(),
            "seed": int(info.seed), "episodes": None if info.episodes is None else int(info.episodes),
            "total_steps": info.total_steps, "initial_corrections": int(learner.corrections),
            "evaluation": bool(info.evaluation), "session": self.session,
            "rerun_version": rr.__version__,
        }
        blob = np.zeros(0, dtype=np.uint8)
        if learner.corrections and self.initial_policy is not None:
            blob = np.fromfile(self.initial_policy, dtype=np.uint8)
        elif learner.corrections:
            with tempfile.TemporaryDirectory() as folder:
                path = learner.save(Path(folder) / "initial.npz")
                blob = np.frombuffer(path.read_bytes(), dtype=np.uint8)
        self.rec.send_property(PROPERTY, rr.AnyValues(header=json.dumps(header), initial_policy=blob))

    def on_step(self, event: StepEvent) -> None:
        """Queue the step's row; send when enough corrections or steps are held."""
        corrected = event.update is not None
        row = np.concatenate([[event.episode, float(corrected)], np.asarray(event.state, dtype=np.float64).ravel(),
                              np.asarray(event.action.action, dtype=np.float64).ravel(),
                              np.asarray(event.h, dtype=np.float64).ravel()])
        self.on_rows(np.array([event.step]), row[None, :])

    def on_rows(self, steps: np.ndarray, rows: np.ndarray) -> None:
        """Queue many steps at once, sent when enough corrections or steps are held.

        Args:
            steps: their global step indices ``(B,)``.
            rows: ``(B, 2 + d + 2k)``: episode, corrected (0/1), state, action, h, as ``on_step`` makes them.
        """
        self._rows.append(np.asarray(rows, dtype=np.float64))
        self._steps.extend(int(s) for s in steps)
        self._held_corrections += int(np.count_nonzero(rows[:, 1]))
        if self._held_corrections >= self.corrections or len(self._steps) >= self.batch:
            self.flush()

    def on_episode_end(self, record: EpisodeRecord) -> None:
        """Send what is queued."""
        self.flush()

    def on_session_end(self, history: History) -> None:
        """Send what is queued."""
        self.flush()

    def flush(self) -> None:
        """Send the queued rows as one chunk on the ``step`` timeline."""
        if not self._rows:
            return
        import pyarrow as pa  # comes with rerun-sdk
        import rerun as rr

        block = np.concatenate(self._rows, axis=0)
        # An Arrow array goes in as it is; a numpy one is first turned into a Python list of one-element lists.
        flat = pa.array(block.ravel())
        columns = [c.partition([block.shape[1]] * block.shape[0]) for c in rr.AnyValues.columns(row=flat)]
        self.rec.send_columns(STEPS_ENTITY, indexes=[rr.TimeColumn("step", sequence=self._steps)], columns=columns)
        self._rows, self._steps = [], []
        self._held_corrections = 0


@dataclasses.dataclass
class SessionLog:
    """A session's log read back from its recording.

    Attributes:
        header: the session's header (learner, config, env, bounds, seed).
        initial_policy: the bytes of the policy file the session started from, or empty.
        steps: the global step index of every row ``(T,)``, ascending.
        rows: ``(T, 2 + d + 2k)``: episode, corrected (0/1), state, action, h.
        notes: what reading it took, for a person (a recording of another Rerun version, migrated on the fly).
    """

    header: dict
    initial_policy: bytes
    steps: np.ndarray
    rows: np.ndarray
    notes: list[str] = dataclasses.field(default_factory=list)

    @property
    def corrections(self) -> int:
        """How many of the logged steps carry a correction."""
        return int(self.rows[:, 1].sum()) if self.rows.size else 0

    def split(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The rows as (episode ``(T,)``, corrected ``(T,)``, states ``(T, d)``, actions ``(T, k)``, h ``(T, k)``)."""
        d = int(self.header["observation_dim"])
        k = len(self.header["action_low"])
        r = self.rows.reshape(-1, 2 + d + 2 * k)
        return (r[:, 0].astype(int), r[:, 1] > 0, r[:, 2:2 + d], r[:, 2 + d:2 + d + k],
                r[:, 2 + d + k:].astype(int))


def read_log(chunks: Any) -> SessionLog | None:
    """The session log in a recording's chunks (an iterable of ``rerun.chunk.Chunk``), or None if it has none."""
    header: dict | None = None
    blob = b""
    steps: list[int] = []
    rows: list[list[float]] = []
    for chunk in chunks:
        entity = chunk.entity_path
        if entity == f"/__properties/{PROPERTY}":
            batch = chunk.to_record_batch()
            if "header" in batch.schema.names:
                header = json.loads(batch.column("header").to_pylist()[-1][0])
                policy = batch.column("initial_policy").to_pylist()[-1] if "initial_policy" in batch.schema.names \
                    else None
                blob = bytes(policy or [])
        elif entity == f"/{STEPS_ENTITY}" and not chunk.is_static:
            batch = chunk.to_record_batch()
            if "row" not in batch.schema.names or "step" not in batch.schema.names:
                continue
            steps.extend(batch.column("step").to_pylist())
            rows.extend(batch.column("row").to_pylist())
    if header is None:
        return None
    order = np.argsort(np.asarray(steps, dtype=np.int64), kind="stable")
    unique_steps, keep = np.unique(np.asarray(steps, dtype=np.int64)[order], return_index=True)
    width = 2 + int(header["observation_dim"]) + 2 * len(header["action_low"])
    table = np.array([rows[i] for i in order[keep]], dtype=np.float64).reshape(-1, width)
    return SessionLog(header=header, initial_policy=blob, steps=unique_steps, rows=table)
