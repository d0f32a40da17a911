"""The dashboard off the loop: a worker process that keeps a replica of the learner and logs everything.

The loop's process only queues the steps it already has (a few hundred bytes each); the worker, on the other
core, makes the same changes in the same order to its own copy of the learner, so the copy equals the learner.
A learner that can feed its changes (GPC: ``open_feed``) sends what each correction computed, the new rows of
its factors and a deletion's rotations (O(N) numbers), and the copy applies them without a solve; any other
learner's corrections are repeated (its updates are deterministic). In a session paced in real time the copy
holds no factors of its own: the learner's live in memory both processes map (``GPC.share``, before the fork),
and the copy reads them under a sequence lock, only to solve map points afresh (``GPC.follow``). An unpaced
session's worker lags the loop by far, and the factors it needs are those of the past: it keeps its own.

The worker steps its own copy of the environment with the same seeds and actions to render frames, and runs
``RerunDashboard`` on them. The loop never waits for it: in a session paced
in real time a worker that falls behind skips intermediate map states (never steps or corrections) and
catches up; in an unpaced session it keeps every map state, and the session waits for it at the end.

The worker is forked from the loop's process before the first step, so its learner starts as an exact copy.
The dashboard's modules (Rerun and what its blueprint types load) are imported when the observer is made,
before the session, so the fork inherits them and the worker starts at once; the loop's process makes no
recording stream and logs nothing. If the loop's process dies, the worker notices and closes the recording
(the file keeps its footer).
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import gc
import json
import multiprocessing
import os
import pickle
import platform
import select
import signal
import struct
import tempfile
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gpc.gp import load_compiled
from gpc.loop import RESET_ROLES, EpisodeRecord, History, Observer, SessionInfo, StepEvent, episode_seed
from gpc.protocols import Action
from viz.maps import MAP_MEMORY

# The sequence lock over a shared factor relies on stores and loads staying in program order between cores, which
# x86-64 guarantees and weaker memory models (ARM, POWER) do not without barriers Python cannot issue.
SHARES_FACTORS = platform.machine().lower() in ("x86_64", "amd64")
SNAPSHOT_BYTES = 64 << 20
"""Factors up to this size together are also left to the worker as they are at the fork (``GPC.share``): it builds
its first maps from them at once, instead of between the loop's corrections, for at most this much memory more."""

__all__ = ["BackgroundDashboard", "DashboardOptions"]


@dataclass(frozen=True)
class DashboardOptions:
    """What the worker's dashboard is made of (everything picklable).

    Attributes:
        save: the ``.rrd`` file to write, or None.
        viewer: "spawn", "serve" or "none".
        grpc_url: the viewer's gRPC address to stream to, or None.
        map_size: grid points per side of the maps.
        map_every: log the maps after this many corrections (and at every episode end).
        frame_every: log every K-th frame.
        teacher_label: who teaches, for the explanation panel.
        keys_text: the key map for a person.
        live: paced in real time: skip map states while behind instead of keeping every one.
        blind: the explanation panel names neither the learner nor its algorithm (a study's participant).
        cue_threshold: show "feedback wanted" over the frame while the query probability is at least this.
        replica_out: save the worker's replica of the learner here at the end (a check that it equals the
            learner), or None.
        stats_out: write the worker's measurements here as JSON at the end (each correction's delay until a
            map state showing it was logged, in seconds; map states drawn; whether it read shared factors), or None.
        session: what the command line made of the session (JSON-able), for the recording's header.
        map_memory: the most bytes the maps' grids may take before they thin out (``viz.maps.LearnerMaps``).
        share: in a live session, read the learner's factors from memory it shares with the loop's process
            instead of keeping copies (where the learner can: GPC, on x86-64).
    """

    save: Any = None
    viewer: str = "none"
    grpc_url: str | None = None
    map_size: int = 64
    map_every: int = 5
    frame_every: int = 1
    teacher_label: str = ""
    keys_text: str = ""
    live: bool = False
    blind: bool = False
    cue_threshold: float | None = None
    replica_out: Any = None
    stats_out: Any = None
    session: Any = None
    map_memory: Any = MAP_MEMORY
    share: bool = True


class BackgroundDashboard(Observer):
    """An observer that hands the session to a dashboard worker process.

    Args:
        spec: the environment's ``EnvSpec``.
        options: the dashboard's options.
        flush_seconds: the longest a step waits in this process before it is sent.
        close_timeout: the longest ``close`` waits for the worker to finish (it is then stopped; the recording
            keeps what reached it).
    """

    def __init__(self, spec: Any, options: DashboardOptions, flush_seconds: float = 0.05,
                 close_timeout: float = 600.0) -> None:
        import viz.blueprint
        import viz.dashboard  # noqa: F401  (loaded here, inherited by the fork)

        viz.blueprint.make_blueprint(spec, 1)  # the blueprint types load their encoders on first use
        load_compiled()  # and the grids' compiled code, which the worker then shares instead of loading its own
        self.spec = spec
        self.options = options
        self.flush_seconds = float(flush_seconds)
        self.close_timeout = float(close_timeout)
        self._outbox: _Outbox | None = None
        self._process: Any = None
        self._buffer: list[StepEvent] = []
        self._times: list[float] = []  # when each buffered step happened (for the maps' latency)
        self._feeds: list[Any] = []  # each buffered step's learner changes (mirroring learners), or None
        self._learner: Any = None  # the learner whose changes are fed to the worker (GPC), or None
        self.shared = False  # whether the worker reads the learner's factors where they are (set at the fork)
        self._paced = False  # whether the loop says when it waits (``on_wait`` came)
        self._due = False  # a correction waits to be sent
        self._initial: Path | None = None  # a continued policy's starting point, written before the fork
        self._last_flush = 0.0
        self._closed = False
        self._deadline = 0.0
        self.worker_exitcode: int | None = None

    def on_session_start(self, info: SessionInfo) -> None:
        """Fork the worker: it starts with an exact copy of the learner, as it is before the first step.

        In a live session a learner that can (``share``) moves its factors into memory the worker maps too, and
        the worker's copy follows them instead of holding its own; a continued policy's starting point, which
        the recording keeps, is then written here, before the loop can change the factors.
        """
        learner = info.learner
        self.shared = bool(self.options.live and self.options.share and SHARES_FACTORS and hasattr(learner, "follow")
                           and learner.share(SNAPSHOT_BYTES))
        if self.shared and learner.corrections:
            fd, name = tempfile.mkstemp(prefix="gpc-initial-", suffix=".npz")
            os.close(fd)
            self._initial = learner.save(name)
        context = multiprocessing.get_context("fork")
        reader, writer = context.Pipe(duplex=False)
        # What is alive now lives on in both processes: out of the collector's sight, its pages stay shared
        # instead of being copied when a collection in either process writes to the objects' headers (no
        # gc.collect() first: with Rerun and Box2D loaded it takes ~0.1 s, a fifth of a fast session).
        gc.freeze()
        self._process = context.Process(
            target=_work_or_say, name="gpc-dashboard", daemon=True,
            args=((reader, writer), self.spec, info.learner, info.episodes, info.seed, self.options, os.getpid(),
                  info.evaluation, self.shared, self._initial),
        )
        # SIGINT and SIGTERM are held back across the fork: the child inherits the session's handlers until it
        # ignores both, and a signal in between must not run them there.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            self._process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
        reader.close()
        atexit.register(self._kill)
        self._outbox = _Outbox(writer)
        # The loop's learner moves to pages of its own, so that its updates never wait for copies of pages it
        # shares with the worker (at 3000/5000 points the first deletion after the fork stalled a step > 100 ms).
        # Shared factors are no copies: both processes map the same pages, and writing them copies nothing.
        if hasattr(info.learner, "unshare") and not self.shared:
            info.learner.unshare()
        elif self.shared:
            info.learner.release()  # the snapshot of small factors is the worker's alone now
        # After the fork: the worker's copy must not record its own changes.
        if hasattr(info.learner, "open_feed"):
            self._learner = info.learner
            self._learner.open_feed()
        self._last_flush = time.perf_counter()

    def on_episode_start(self, episode: int, state: np.ndarray) -> None:
        """Queued in order with the steps."""
        self._flush()
        self._outbox.put(("episode", episode, np.array(state)))

    def on_step(self, event: StepEvent) -> None:
        """Buffer the step; send the buffer every ``flush_seconds`` (and after a correction, when live).

        In a session paced in real time a correction goes when the loop next waits (``on_wait``), right after it
        chose the next action: the worker's work on it then runs while the loop sleeps, not while it acts.
        """
        now = time.perf_counter()
        self._buffer.append(event)
        self._times.append(now)
        self._feeds.append(self._learner.read_feed() if self._learner is not None and event.update is not None
                           else None)
        if event.update is not None and self.options.live:
            self._due = True
        # A live session's correction goes at once, to reach the maps soon; an unpaced one's wait for the batch
        # (every message has a fixed cost in both processes, and an unpaced session corrects every few ms).
        if ((self._due and not self._paced) or now - self._last_flush >= self.flush_seconds
                or len(self._buffer) >= 512):
            self._flush(now)

    def on_wait(self) -> None:
        """The paced loop has chosen its next action and waits: send what a correction made due."""
        self._paced = True
        if self._due:
            self._flush()

    def on_episode_end(self, record: EpisodeRecord) -> None:
        """Queued in order with the steps."""
        self._flush()
        self._outbox.put(("episode_end", record))

    def on_session_end(self, history: History) -> None:
        """Tell the worker the session ended and wait (bounded) for it to write the rest."""
        self.close()

    def close(self) -> None:
        """Send what is left and wait for the worker, at most ``close_timeout`` seconds.

        Cut short by a ``KeyboardInterrupt``, it can be called again to go on waiting. The worker ignores SIGINT
        and SIGTERM (see ``_work``): one this process gives up on is killed, here or when this process exits.
        """
        if self._process is None or self.worker_exitcode is not None:
            return
        if not self._deadline:  # set first: a call cut short before it must not leave a deadline in the past
            self._deadline = time.monotonic() + self.close_timeout
        if not self._closed:
            self._flush()
            if self._learner is not None:
                self._learner.close_feed()
            self._outbox.put(("end",))
            self._closed = True
        self._outbox.close(self._deadline, self._process.is_alive)
        # In short joins, so that a signal that reached another thread is still handled (see ViewerProcess.wait).
        while self._process.is_alive() and time.monotonic() < self._deadline:
            self._process.join(0.25)
        self._kill()
        self.worker_exitcode = self._process.exitcode
        if self._initial is not None:
            self._initial.unlink(missing_ok=True)
        atexit.unregister(self._kill)

    def _kill(self) -> None:
        """End the worker now if it is still running (multiprocessing's exit would SIGTERM it, and wait forever)."""
        if self._process is not None and self._process.is_alive():
            self._process.kill()
            self._process.join(5)

    def _flush(self, now: float | None = None) -> None:
        if self._buffer:
            self._outbox.put(("steps", _pack(self._buffer), self._times, self._feeds))
            self._buffer, self._times, self._feeds = [], [], []
        self._due = False
        self._last_flush = time.perf_counter() if now is None else now


PIPE_BYTES = 1 << 20
"""The pipe's capacity asked for (1 MiB, Linux's default limit for an unprivileged process)."""


class _Outbox:
    """The loop's end of the pipe to the worker: it never blocks and starts no thread.

    A message is pickled here and written as far as the pipe takes it; the rest waits in order and goes with
    the next message (or at ``close``). ``multiprocessing.Queue`` would pickle and write on a thread of its own,
    which competes with the loop for the interpreter lock at every message (0.13 s of a 0.48 s unpaced Pendulum
    session, measured with a worker that only read), and a blocking write would make the loop wait for a
    worker that is behind. The framing is ``multiprocessing.connection``'s (a 4-byte big-endian length), so
    the worker reads with ``Connection.recv``.
    """

    def __init__(self, connection: Any) -> None:
        self._connection = connection  # kept: it owns the descriptor
        self._fd = connection.fileno()
        os.set_blocking(self._fd, False)
        # What is in the pipe outlives this process: a large pipe leaves less in ``_pending`` for a crash to lose
        # while the worker is busy (Linux allows an unprivileged process up to /proc/sys/fs/pipe-max-size).
        with contextlib.suppress(AttributeError, OSError):  # not Linux, or a lower limit: the default pipe
            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        self._pending: deque[memoryview] = deque()
        self.broken = False  # the worker is gone: messages are dropped (the session goes on without it)

    def put(self, message: tuple) -> None:
        """Queue a message and write what the pipe takes now."""
        if self.broken:
            return
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        self._pending.append(memoryview(struct.pack("!i", len(data)) + data))
        try:
            self._write()
        except OSError:  # EPIPE: the worker died; the loop must not
            self.broken = True
            self._pending.clear()

    def _write(self) -> bool:
        """Write queued bytes until the pipe is full; True when nothing is left. A reader gone is an OSError."""
        while self._pending:
            chunk = self._pending[0]
            try:
                written = os.write(self._fd, chunk)
            except BlockingIOError:
                return False
            if written == len(chunk):
                self._pending.popleft()
            else:
                self._pending[0] = chunk[written:]
        return True

    def close(self, deadline: float, alive: Any) -> None:
        """Write the rest, waiting for the reader until ``deadline`` (or until ``alive()`` is false), and close."""
        try:
            while not self._write() and alive() and time.monotonic() < deadline:
                select.select([], [self._fd], [], 0.25)  # short waits: a signal on another thread is handled
        except OSError:  # the worker is gone (or this end closed): nothing can be delivered
            pass
        # Not on a KeyboardInterrupt: the caller may go on waiting, and what is pending must still go.
        self._pending.clear()
        self._connection.close()


def _pack(events: list[StepEvent]) -> tuple:
    """Steps as a few arrays: pickling them costs a sixth of pickling the events' many small arrays."""
    ints = np.array([(e.episode, e.step, e.t, e.done) for e in events], dtype=np.int64)
    rewards = np.array([e.reward for e in events], dtype=np.float64)
    states = np.array([e.state for e in events], dtype=np.float64)
    next_states = np.array([e.next_state for e in events], dtype=np.float64)
    acts = np.array([(e.action.action, e.action.policy_std, e.action.human_std, e.action.query_probability, e.h)
                     for e in events], dtype=np.float64)
    rare = {i: (e.update, e.sources) for i, e in enumerate(events) if e.update is not None or e.sources}
    return ints, rewards, states, next_states, acts, rare


def _log_rows(packed: tuple) -> tuple[np.ndarray, np.ndarray]:
    """The session log's rows of packed steps (``ReplayLog.on_rows``), in a few array operations."""
    ints, _, states, _, acts, rare = packed
    corrected = np.zeros(ints.shape[0])
    corrected[[i for i, (update, _) in rare.items() if update is not None]] = 1.0
    rows = np.column_stack([ints[:, 0].astype(np.float64), corrected, states, acts[:, 0], acts[:, 4]])
    return ints[:, 1], rows


def _event(packed: tuple, i: int) -> StepEvent:
    """Step ``i`` of what ``_pack`` packed, as the loop's event (h as integers, as teachers give it)."""
    ints, rewards, states, next_states, acts, rare = packed
    episode, step, t, done = (int(v) for v in ints[i])
    a = acts[i]
    update, sources = rare.get(i, (None, ()))
    return StepEvent(episode, step, t, states[i], Action(a[0], a[1], a[2], a[3]), a[4].astype(np.int64), update,
                     float(rewards[i]), next_states[i], bool(done), sources)


def _work_or_say(*args: Any) -> None:
    """``_work``, with a failure (a full disk as the recording opens) one line on stderr instead of a traceback.

    The session hears of it as the worker's exit code and from the recording's check (``verify_recording``).
    """
    try:
        _work(*args)
    except Exception as exc:  # noqa: BLE001  (any failure: the session goes on and reports the recording)
        import sys

        print(f"gpc: warning: the dashboard stopped: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}",
              file=sys.stderr)
        sys.exit(1)


def _work(pipe: tuple[Any, Any], spec: Any, learner: Any, episodes: int, seed: int, options: DashboardOptions,
          parent: int, evaluation: bool = False, shared: bool = False, initial: Path | None = None) -> None:
    """The worker's main loop: replay every message into the replica, the env copy and the dashboard."""
    # Ctrl-C and SIGTERM reach the whole process group (a terminal, `timeout`, `kill -- -PGID`): the loop's
    # process handles them and ends the session, and the worker must go on to write what the session sent until
    # then and close the recording. The session ends it (SIGKILL) only if it gives up waiting; a worker whose
    # session died closes the recording itself. (Both were blocked across the fork, so the session's handlers
    # never run here; one sent meanwhile is discarded with the others.)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    # The loop comes first: where the two compete for a core (the worker's Rerun threads, a busy machine), the
    # scheduler gives the loop its time and the worker what is left.
    os.nice(10)
    # The fork inherited the pipe's writing end too; closed here, a parent that dies (even mid-message) leaves
    # the pipe with no writer, so reading it ends (EOFError) instead of waiting forever.
    inbox, writer = pipe
    writer.close()
    if shared:  # before anything reads it: the factors are the loop's, and change under the worker's feet
        learner.follow()
    from gpc.envs import make_env
    from viz.blueprint import make_blueprint
    from viz.dashboard import RerunDashboard
    from viz.frames import scene_for
    from viz.stream import Sinks, open_stream

    env = make_env(spec, render_mode="rgb_array")
    scene = scene_for(env)
    # A drawing made from the observations needs no copy of the env in step with the session.
    steps_env = scene is None
    blueprint = make_blueprint(spec, learner.action_low.size, is_gp=learner.has_gp_maps,
                               with_keys=bool(options.keys_text), map_size=options.map_size,
                               scene_size=None if scene is None else scene.size,
                               credit=bool(getattr(learner, "remembers_acts", False)))
    rec = open_stream(Sinks(options.save, options.viewer, options.grpc_url), blueprint)
    dashboard = RerunDashboard(spec, rec, map_size=options.map_size, map_every=options.map_every,
                               frame_every=options.frame_every, teacher_label=options.teacher_label,
                               keys_text=options.keys_text, blind=options.blind,
                               cue_threshold=options.cue_threshold, recentre_budget=0.1 if options.live else None,
                               map_memory=options.map_memory)

    class _Teacher:  # what the explanation panel reads of the session's teacher
        control = None

    info = SessionInfo(env=env, learner=learner, teacher=_Teacher(), episodes=episodes, seed=seed,
                       evaluation=evaluation)
    dashboard.on_session_start(info)
    from viz.replaylog import ReplayLog  # the recording is also the session's log, for `gpc replay`

    log = ReplayLog(rec, spec, session=options.session, initial_policy=initial)
    log.on_session_start(info)  # before the replica learns: its config and starting policy
    if initial is not None:  # read: it goes now, whatever happens to the loop's process later
        initial.unlink(missing_ok=True)
    # A learner that feeds its changes is mirrored from them; another is replayed, and if its corrections
    # depend on what it acted on (credit assignment) it must see every act.
    mirrors = hasattr(learner, "apply_feed")
    replays_acts = learner.remembers_acts and not mirrors
    history = History()
    pending: list[float] = []  # when the corrections not yet on a logged map happened
    latencies: list[float] = []
    try:
        while True:
            try:
                # Maps that wait for their grids (a copy that follows shared factors solves them between the
                # loop's corrections) are drawn in the time the worker would otherwise wait for a message.
                waiting = dashboard.maps_waiting
                if not inbox.poll(0.05 if waiting else 1.0):
                    if os.getppid() != parent:  # the loop's process died: keep what came, close the file
                        break
                    if waiting and options.live:
                        drawn = dashboard.map_states
                        dashboard.catch_up()
                        if dashboard.map_states != drawn and pending:
                            now = time.perf_counter()
                            latencies.extend(now - t for t in pending)
                            pending.clear()
                    continue
                message = inbox.recv()
            except (EOFError, OSError, pickle.UnpicklingError):  # the loop's process died while sending
                break
            kind = message[0]
            if kind == "end":
                break
            if kind == "episode":
                _, episode, state = message
                if steps_env:
                    env.reset(seed=episode_seed(seed, episode, RESET_ROLES[evaluation]))
                learner.new_episode()
                dashboard.on_episode_start(episode, state)
            elif kind == "steps":
                if options.live:
                    dashboard.skip_maps = inbox.poll(0)  # behind: draw only once caught up
                packed, times, feeds = message[1], message[2], message[3]
                log.on_rows(*_log_rows(packed))
                ints, _, _, next_states, acts, rare = packed
                # Steps without a correction go to the dashboard in runs, as arrays, where nothing needs them
                # one by one (an env to step for its frames, a replayed act, the AL cue).
                bulk = not steps_env and not replays_acts and dashboard.cue_threshold is None
                i, count = 0, ints.shape[0]
                while i < count:
                    if bulk and i not in rare:
                        j = i
                        while j < count and j not in rare:
                            j += 1
                        dashboard.on_quiet_steps(ints[i:j, 1], ints[i:j, 0], next_states[i:j], acts[i:j, 0],
                                                 acts[i:j, 3])
                        i = j
                        continue
                    event, at, feed = _event(packed, i), times[i], feeds[i]
                    i += 1
                    if replays_acts:
                        learner.act(event.state)
                    if event.update is not None:
                        if not mirrors:
                            learner.correct(event.state, event.action.action, event.h)
                        elif feed is not None:
                            learner.apply_feed(feed)
                        pending.append(at)
                    if steps_env:
                        env.step(event.action.action.astype(env.action_space.dtype))
                    drawn = dashboard.map_states
                    dashboard.on_step(event)
                    if dashboard.map_states != drawn and pending:
                        now = time.perf_counter()
                        latencies.extend(now - t for t in pending)
                        pending.clear()
                if dashboard.skip_maps and not inbox.poll(0):
                    dashboard.catch_up()
                    if pending:
                        now = time.perf_counter()
                        latencies.extend(now - t for t in pending)
                        pending.clear()
            elif kind == "episode_end":
                dashboard.skip_maps = False
                drawn = dashboard.map_states
                dashboard.on_episode_end(message[1])
                if dashboard.map_states != drawn and pending:
                    now = time.perf_counter()
                    latencies.extend(now - t for t in pending)
                    pending.clear()
                log.on_episode_end(message[1])
                history.episodes.append(message[1])
    finally:
        log.on_session_end(history)
        dashboard.on_session_end(history)
        env.close()
        if options.replica_out is not None:
            learner.save(options.replica_out)
        if options.stats_out is not None:
            Path(options.stats_out).write_text(json.dumps({"map_latency_s": latencies,
                                                          "map_states": dashboard.map_states, "shared": shared}))
