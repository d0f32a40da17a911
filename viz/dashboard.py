"""The Rerun dashboard: an observer of the teaching loop that logs every step into the stream it is handed.

One ``log_*`` method per panel, entity paths as in the README's recording layout, styling logged once as
static, and the blueprint built in one place (``viz.blueprint``). The entry point opens the stream and decides
where it goes (``viz.stream``, ``gpc.app.sinks``); logging is fire-and-forget: the loop never waits on a viewer.

Entity paths: ``env/frame``; ``maps/{policy,policy_uncertainty,human_uncertainty,learning_rate,
human_state_action}/a{j}``; overlays ``maps/trajectory``, ``maps/dictionary/a{j}``, ``maps/feedback/a{j}``;
colour bars ``maps/scales/<kind>/a{j}`` (their labels follow each map state: ``viz.scales.Scale.fit``);
``curves/{return,corrections,learning_rate,dictionary_size,query_probability}``; ``events/feedback/a{j}`` (a
line per correction of action dimension j); ``about``. Timelines: ``step`` (global), ``episode`` and ``wall``
(seconds since the session started).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence

import numpy as np
import rerun as rr

from gpc.loop import EpisodeRecord, History, Observer, SessionInfo, StepEvent
from viz.blueprint import action_names, axis_title, short_label
from viz.frames import encode_jpeg, scene_for
from viz.maps import MAP_MEMORY, LearnerMaps
from viz.scales import Scale, scale_for

__all__ = ["RerunDashboard"]

FLUSH_SECONDS = 10.0
"""The longest the end of a session waits for its stream to reach the sinks (a file takes well under a second)."""

PLUS = (46, 204, 113)  # +1: "more"
# One colour per action dimension, the same in every curve.
ACTION_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]
MINUS = (231, 76, 60)  # -1: "less"
TRAJECTORY = (255, 255, 255)
DICTIONARY = (20, 20, 20)
COLUMNS_EVERY = 0.25
"""Seconds (wall clock) between two sends of the queued per-step rows: a live viewer's curves lag by at most this."""


class RerunDashboard(Observer):
    """Streams a teaching session to Rerun.

    Args:
        spec: the environment's ``EnvSpec`` (names, slice, labels).
        rec: the recording stream to log into, its sinks already set (``viz.stream.open_stream``, or an
            in-memory stream in tests); the dashboard closes it at the session's end.
        map_size: grid points per side of the maps.
        map_every: log the maps after this many corrections (and at every episode's end): rate caps count the
            session's own clock, so a recording looks the same whether the session ran paced or flat out.
        frame_every: log every K-th frame of the environment.
        jpeg_quality: the frames' JPEG quality.
        teacher_label: who teaches, for the explanation panel.
        keys_text: the key map, shown in a panel when a person teaches.
        blind: say nothing that names the learner or its algorithm (a study's participant).
        cue_threshold: with active learning and a person, show "feedback wanted" over the environment's frame
            while the learner's largest query probability (eq. 9) is at least this (None: no cue).
        recentre_budget: in a session paced in real time, the largest fraction of the wall time that re-centring
            the slice may take (None: re-centre at every episode's start, so that the recording follows the
            session's clock alone). Re-centring costs O(N²·M): at 3000-point dictionaries about ten seconds.
        map_memory: the most bytes the maps' grids may take (``LearnerMaps``; None: no limit).
    """

    def __init__(
        self,
        spec: object,
        rec: rr.RecordingStream,
        map_size: int = 64,
        map_every: int = 5,
        frame_every: int = 1,
        jpeg_quality: int = 75,
        teacher_label: str = "",
        keys_text: str = "",
        blind: bool = False,
        cue_threshold: float | None = None,
        recentre_budget: float | None = None,
        map_memory: int | None = MAP_MEMORY,
    ) -> None:
        if map_size < 4 or frame_every < 1 or map_every < 1:
            raise ValueError("map_size must be ≥ 4, frame_every ≥ 1 and map_every ≥ 1")
        self.spec = spec
        self.rec = rec
        self.map_size = int(map_size)
        self.map_every = int(map_every)
        self.frame_every = int(frame_every)
        self.jpeg_quality = int(jpeg_quality)
        self.keys_text = keys_text
        self.teacher_label = teacher_label
        self.blind = bool(blind)
        self.cue_threshold = cue_threshold
        self.recentre_budget = recentre_budget
        self.map_memory = map_memory
        self._recentre_due = 0.0
        self._cue_on = False
        # Set by a live worker that has fallen behind the loop: due map states are skipped (the next one drawn
        # shows every correction so far), never steps or corrections.
        self.skip_maps = False
        self.map_states = 0  # how many map states have been logged
        self._since_map = 0
        self._maps: LearnerMaps | None = None
        self._closed = False
        self._env = None
        self._renders = False
        self._scene = None
        self._learner = None
        self._started = 0.0
        self._columns_sent = 0.0  # when the queued per-step columns were last sent (wall clock)
        self._pending_time: tuple[int, int] | None = None
        self._maps_dirty = True
        self._maps_waiting = False
        self._trajectory: list[np.ndarray] = []
        self._feedback: list[list[tuple[np.ndarray, int]]] = []
        self._query: list[tuple[int, int, float, np.ndarray]] = []
        self._episodes: list[tuple[int, int, float, float, np.ndarray, float]] = []
        self._last_step = 0
        self._corrections: list[tuple[int, int, float, np.ndarray]] = []
        self._credit: list[tuple[int, int, float, float]] = []
        self._events: list[list[tuple[int, int, float, str]]] = []  # per action dimension
        self._bar_texts: dict[tuple[str, int], list[str]] = {}  # the colour bars' labels as last logged
        self._marks_dirty = False
        self._corrected: list[np.ndarray] = []
        self._by_source: dict[str, int] = {}

    # ------------------------------------------------------------------ session lifecycle
    def on_session_start(self, info: SessionInfo) -> None:
        """The static parts and the first maps."""
        self._env, self._learner = info.env, info.learner
        self._scene = scene_for(info.env)
        self._renders = self._scene is not None or getattr(info.env, "render_mode", None) == "rgb_array"
        k = info.learner.action_low.size
        self._started = time.perf_counter()
        self._feedback = [[] for _ in range(k)]
        self._events = [[] for _ in range(k)]
        self._maps = LearnerMaps(info.learner, self.spec, self.map_size, memory=self.map_memory)
        # Before the static parts: the first slice (logged with them) is on the timelines from step 0.
        self._set_time(step=0, episode=0)
        self.log_static(info)
        if self._scene is not None:
            self._scene.log_static(self.rec)
        self.log_maps()

    def on_episode_start(self, episode: int, state: np.ndarray) -> None:
        """Clear the episode's trajectory and feedback marks (after logging the last episode's).

        Where the state has more coordinates than the slice shows, the slice follows the teaching: the other
        coordinates are re-centred on the mean of the previous episode's corrected states (the grids are then
        built anew, an O(N²·M) cost once per episode, off the loop in the dashboard worker; in a paced session
        no more often than ``recentre_budget`` allows).
        """
        self.log_marks()
        due = self.recentre_budget is None or time.perf_counter() >= self._recentre_due
        if self._corrected and self._maps is not None and self._maps.view_dim > 2 and due:
            base = np.asarray(self.spec.to_view(np.array(self._corrected)), dtype=np.float64).mean(axis=0)
            started = time.perf_counter()
            self._maps.close()
            self._maps = LearnerMaps(self._learner, self.spec, self.map_size, base=base, memory=self.map_memory)
            if self.recentre_budget is not None:
                took = time.perf_counter() - started
                self._recentre_due = time.perf_counter() + took / max(self.recentre_budget, 1e-6)
            self._set_time(step=None, episode=episode)
            self.log_slice()
            self._maps_dirty = True
        self._corrected = []
        self._trajectory = [np.asarray(state, dtype=np.float64)]
        self._feedback = [[] for _ in self._feedback]
        self._set_time(step=None, episode=episode)
        for j in range(len(self._feedback)):  # flat clears: Rerun deprecates recursive ones
            self.rec.log(f"maps/feedback/a{j}", rr.Clear(recursive=False))

    def on_step(self, event: StepEvent) -> None:
        """Frame, trajectory, corrections and (when due) the maps."""
        # This runs on every step of sessions that go at thousands of steps a second: as few numpy calls as
        # possible, and rows are queued as plain tuples until a batch is sent.
        self._pending_time = (event.step, event.episode)  # stamped only if this step logs anything
        self._last_step = event.step
        self._trajectory.append(np.array(event.next_state, dtype=np.float64))  # a copy: envs may reuse buffers
        if self._renders:
            self.log_frame(event)
        q = event.action.query_probability
        if math.isfinite(q.sum()):
            self._query.append((event.step, event.episode, time.perf_counter() - self._started, q))
            if self.cue_threshold is not None and (float(q.max()) >= self.cue_threshold) != self._cue_on:
                self.log_cue(not self._cue_on)
        if event.update is not None:
            for who in event.sources:
                if who:
                    self._by_source[who] = self._by_source.get(who, 0) + 1
            self._corrected.append(event.state)
            self.log_correction(event)
            self._maps_dirty = True
            self._since_map += 1
            if self._since_map >= self.map_every and not self.skip_maps:
                self.log_maps()
        # Columns are sent in large batches (each message has a fixed cost), and at every map refresh.
        if len(self._query) >= 2048:
            self.log_query_probability()
        if len(self._corrections) >= 512:
            self.log_feedback()

    def on_quiet_steps(self, steps: np.ndarray, episodes: np.ndarray, next_states: np.ndarray,
                       actions: np.ndarray, query: np.ndarray) -> None:
        """What ``on_step`` does for each of these steps, for steps without a correction, in a few array operations.

        For a worker whose env is drawn from its observations (``viz.frames.Scene``) and that shows no active
        learning cue; the arrays are the steps' global indices and episodes ``(B,)``, the states after them
        ``(B, d)``, their actions and query probabilities ``(B, k)``.
        """
        if not len(steps):
            return
        self._pending_time = (int(steps[-1]), int(episodes[-1]))
        self._last_step = int(steps[-1])
        self._trajectory.extend(np.array(next_states, dtype=np.float64))
        wall = time.perf_counter() - self._started
        if self._renders and self._scene is not None:
            due = np.flatnonzero(steps % self.frame_every == 0)
            self._queue_scene(steps[due], episodes[due], wall, next_states[due], actions[due])
        finite = np.isfinite(query.sum(axis=1))
        self._query.extend((int(steps[i]), int(episodes[i]), wall, query[i]) for i in np.flatnonzero(finite))
        if len(self._query) >= 2048:
            self.log_query_probability()

    def on_episode_end(self, record: EpisodeRecord) -> None:
        """Per-episode curves, queued like the per-step columns and sent with them."""
        self._episodes.append((self._last_step, record.episode, time.perf_counter() - self._started, record.ret,
                               record.corrections.astype(np.float64), float(record.dictionary_size)))
        if len(self._by_source) > 1:
            # A person and the oracle teaching together: whose corrections these were, episode by episode.
            self._set_time(step=self._last_step, episode=record.episode)
            for who in ("person", "oracle"):
                self.rec.log(f"curves/corrections_by/{who}", rr.Scalars([float(self._by_source.get(who, 0))]))
            self._by_source = {who: 0 for who in self._by_source}
        if self._maps_dirty and not self.skip_maps:
            self.log_maps()  # every episode's end shows the maps it left
        if len(self._episodes) >= 64:
            self.log_episodes()

    @property
    def maps_waiting(self) -> bool:
        """Whether a map state is due that could not be drawn yet because its grids were not all current."""
        return self._maps_waiting

    def catch_up(self) -> None:
        """Draw the maps now if corrections came since they were last drawn (after skipping while behind)."""
        self.skip_maps = False
        if self._maps_dirty:
            self.log_maps()

    def on_session_end(self, history: History) -> None:
        """Close the stream (the file gets its footer); safe to call more than once."""
        self.close()

    def close(self) -> None:
        """Flush and close every sink."""
        if self._closed:
            return
        self._closed = True
        self.send_columns(force=True)
        if self._maps is not None and self._learner is not None:
            self._stamp()
            self.log_maps()  # the final state
        if self._maps is not None:
            self._maps.close()
        try:
            # Bounded: a viewer that died before it took the stream would hold an unbounded flush forever
            # (Rerun's gRPC client keeps trying to connect), and the session's end with it.
            self.rec.flush(timeout_sec=FLUSH_SECONDS)
        except RuntimeError as exc:
            print(f"gpc: warning: the stream's end did not reach every sink within {FLUSH_SECONDS:g} s (a viewer that "
                  f"went away?): {str(exc).splitlines()[0][:160]}", file=sys.stderr)
        finally:
            self.rec.disconnect()

    # ------------------------------------------------------------------ one function per panel
    def log_static(self, info: SessionInfo) -> None:
        """The explanation panel, the series' styles and the maps' axis labels."""
        from viz.blueprint import explanation

        self.rec.log("about", rr.TextDocument(explanation(self.spec, info, self.teacher_label, blind=self.blind),
                                              media_type=rr.MediaType.MARKDOWN), static=True)
        if self.keys_text:
            # A person's keys or gamepad controls (gpc.app.registry.describe_controls).
            text = (f"# Your controls\n\n```\n{self.keys_text}\n```\n\n"
                    "Hold a control down to keep correcting; the maps change at once.")
            self.rec.log("keys", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
        k = info.learner.action_low.size
        names = self._action_names(k)
        colors = [ACTION_COLORS[j % len(ACTION_COLORS)] for j in range(k)]
        self.rec.log("curves/return", rr.SeriesLines(colors=[(52, 152, 219)], names=["return"], widths=[2]),
                     static=True)
        self.rec.log("curves/corrections", rr.SeriesLines(names=names, colors=colors), static=True)
        self.rec.log("curves/learning_rate", rr.SeriesPoints(names=names, colors=colors, marker_sizes=[2] * k),
                     static=True)
        self.rec.log("curves/dictionary_size", rr.SeriesLines(names=["points"]), static=True)
        self.rec.log("curves/query_probability", rr.SeriesLines(names=names, colors=colors), static=True)
        if getattr(info.learner, "remembers_acts", False):
            self.rec.log("curves/credit_delay", rr.SeriesPoints(names=["steps back"], colors=[(142, 68, 173)],
                                                                marker_sizes=[2]), static=True)
        self.log_axes()
        self.log_scales()
        self.log_slice()

    def log_axes(self) -> None:
        """Tick labels around the maps, in the maps' pixel coordinates (static)."""
        grid = self._maps.grid
        size = grid.size
        labels = self.spec.view_labels or tuple(f"x{i}" for i in range(max(grid.dims) + 1))
        u_name, v_name = axis_title(labels[grid.dims[0]]), axis_title(labels[grid.dims[1]])
        ticks, texts = [], []
        # Tick labels stand off the map's edges (below it and left of it) so that the corner ones do not meet;
        # the axis titles sit below the ticks and above the map.
        pad = max(2.5, size / 16)
        for frac in (0.0, 0.5, 1.0):
            u = grid.lo0 + frac * (grid.hi0 - grid.lo0)
            v = grid.hi1 - frac * (grid.hi1 - grid.lo1)
            ticks.append((0.5 + frac * (size - 1), size + pad))
            texts.append(f"{u:.2g}")
            ticks.append((-1.6 * pad, 0.5 + frac * (size - 1)))
            texts.append(f"{v:.2g}")
        ticks += [(size / 2, size + 2.4 * pad), (size * 0.3, -1.4 * pad)]  # a long title fits above the map
        texts += [f"→ {u_name}", f"↑ {v_name}"]
        self.rec.log("maps/axes", rr.Points2D(ticks, labels=texts, radii=0.01, colors=[(200, 200, 200)],
                                              show_labels=True), static=True)
        k = self._learner.action_low.size
        for j, name in enumerate(self._action_names(k)):
            lo, hi = self._learner.action_low[j], self._learner.action_high[j]
            rows = self._maps.action_rows
            sa_ticks = [(0.5, rows + pad), (size - 0.5, rows + pad), (-1.6 * pad, 0.5), (-1.6 * pad, rows - 0.5),
                        (size / 2, rows + 2.4 * pad), (size * 0.3, -1.4 * pad)]
            sa_texts = [f"{grid.lo0:.2g}", f"{grid.hi0:.2g}", f"{hi:.2g}", f"{lo:.2g}", f"→ {u_name}", f"↑ {name}"]
            self.rec.log(f"maps/human_state_action_axes/a{j}", rr.Points2D(
                sa_ticks, labels=sa_texts, radii=0.01, colors=[(200, 200, 200)], show_labels=True), static=True)

    def map_scales(self, j: int) -> dict[str, Scale]:
        """The colour scale of every map of action dimension j: σ on [0, prior σ], r on [c_r, r_max]."""
        learner = self._learner
        scales = {"policy": scale_for("policy", float(learner.action_low[j]), float(learner.action_high[j]))}
        if learner.has_gp_maps:
            low_rate, r_max = learner.learning_rate_range()
            if low_rate == r_max:  # a constant rate (the ablation's r_c): a scale from 0 keeps the map legible
                low_rate = 0.0
            p_max = learner.policies[j].kernel.prior_std
            h_max = learner.human_models[j].kernel.prior_std
            scales.update({
                "policy_uncertainty": scale_for("policy_uncertainty", 0.0, p_max),
                "human_uncertainty": scale_for("human_uncertainty", 0.0, h_max),
                "learning_rate": scale_for("learning_rate", low_rate, r_max),
                "human_state_action": scale_for("human_state_action", 0.0, h_max),
            })
        return scales

    def log_scales(self) -> None:
        """Beside every map, its colour bar (static); the policy's labels too, the others' with each map state."""
        size = self._maps.grid.size
        cols = _bar_columns(size)
        for j in range(self._learner.action_low.size):
            for kind, scale in self.map_scales(j).items():
                rows = self._maps.action_rows if kind == "human_state_action" else size
                path = f"maps/scales/{kind}/a{j}"
                self.rec.log(path, rr.Transform3D(translation=[size + cols, 0.0, 0.0]), static=True)
                self.rec.log(path, rr.DepthImage(scale.gradient(rows, cols), colormap=scale.colormap,
                                                 depth_range=scale.depth_range), static=True)
                if kind == "policy":  # the action's bounds, whatever the map holds
                    self.log_bar_labels(kind, j, scale, static=True)

    def log_bar_labels(self, kind: str, j: int, scale: Scale, static: bool = False) -> None:
        """A colour bar's values at their heights, and above it what kind of scale it is."""
        size = self._maps.grid.size
        rows = self._maps.action_rows if kind == "human_state_action" else size
        cols = _bar_columns(size)
        ticks = scale.ticks()
        points = [(cols + size / 10, (1 - p) * (rows - 1) + 0.5) for _, p in ticks]
        texts = _tick_texts([value for value, _ in ticks])
        if scale.caption:  # above the bar, reaching left over the map's corner rather than out of the view
            points.append((-cols / 2, -1.4 * _pad(size)))
            texts.append(scale.caption)
        if not static:  # each message costs about as much as a map's labels: only when they change
            if self._bar_texts.get((kind, j)) == texts:
                return
            self._bar_texts[(kind, j)] = texts
        self.rec.log(f"maps/scales/{kind}/a{j}/labels", rr.Points2D(
            points, labels=texts, radii=0.01, colors=[(200, 200, 200)], show_labels=True), static=static)

    def log_slice(self) -> None:
        """Where the coordinates off the slice are held, for the maps' readers.

        σ_h(s, a) spans the first slice coordinate and the action: below it, the value the second slice
        coordinate is held at. With more coordinates than the slice's two, the *slice* tab lists where all the
        others are held (they follow the teaching).
        """
        grid = self._maps.grid
        labels = self.spec.view_labels or tuple(f"x{i}" for i in range(self._maps.view_dim))
        v = grid.dims[1]
        if v != grid.dims[0]:
            size, rows, pad = grid.size, self._maps.action_rows, _pad(grid.size)
            text = f"at {short_label(labels[v])} = {grid.base[v]:.2g}"
            for j in range(self._learner.action_low.size):
                self.rec.log(f"maps/human_state_action/a{j}/held", rr.Points2D(
                    [(size / 2, rows + 3.6 * pad)], labels=[text], radii=0.01, colors=[(200, 200, 200)],
                    show_labels=True), static=self._maps.view_dim <= 2)
        if self._maps.view_dim <= 2:
            return
        held = [f"{labels[i]} = {grid.base[i]:.2f}" for i in range(self._maps.view_dim) if i not in grid.dims]
        also = f"; σ_h(s, a) also holds {labels[v]} = {grid.base[v]:.2f}" if v != grid.dims[0] else ""
        self.rec.log("maps/slice", rr.TextDocument("The maps hold " + ", ".join(held)
                                                   + " (re-centred at an episode's start on the last episode's "
                                                   + "corrections" + (f"; live, when re-centring takes at most "
                                                                      f"{self.recentre_budget:.0%} of the time"
                                                                      if self.recentre_budget else "") + ")"
                                                   + also + "."))

    def log_cue(self, on: bool) -> None:
        """The active-learning cue over the frame: the learner asks for feedback here (logged when it changes)."""
        self._cue_on = on
        self._stamp()
        if on:
            self.rec.log("env/cue", rr.Points2D([(12.0, 14.0)], labels=["feedback wanted"], colors=[MINUS],
                                                radii=6.0, show_labels=True))
        else:
            self.rec.log("env/cue", rr.Clear(recursive=False))

    def log_frame(self, event: StepEvent) -> None:
        """The env's picture every ``frame_every`` steps: vector shapes where we draw it, else its JPEG frame."""
        if self._env is None or not self._renders or event.step % self.frame_every:
            return
        if self._scene is not None:
            self._queue_scene([event.step], [event.episode], time.perf_counter() - self._started,
                              [event.next_state], [event.action.action])
            return
        frame = self._env.render()
        if frame is not None:
            self._stamp()
            self.rec.log("env/frame", rr.EncodedImage(contents=encode_jpeg(frame, self.jpeg_quality),
                                                      media_type="image/jpeg"))

    def _queue_scene(self, steps: Sequence, episodes: Sequence, wall: float, observations: Sequence,
                     actions: Sequence) -> None:
        """Queue vector frames (one per step given); send them once there are enough for one message."""
        for step, episode, observation, action in zip(steps, episodes, observations, actions, strict=True):
            self._scene.add(int(step), int(episode), wall, observation, action)
        if len(self._scene) >= 256:
            self.log_scene()

    def send_columns(self, force: bool = False) -> None:
        """Send the queued per-step rows (frames, corrections, query probabilities, episodes) if it is time.

        Their rows carry their own times, so when they are sent changes only how soon a live viewer shows them,
        while every message has a fixed cost: with the maps, but at most every ``COLUMNS_EVERY`` seconds.
        """
        now = time.perf_counter()
        if not force and now - self._columns_sent < COLUMNS_EVERY:
            return
        self._columns_sent = now
        self.log_feedback()
        self.log_query_probability()
        self.log_episodes()
        self.log_scene()

    def log_scene(self) -> None:
        """Send the queued vector frames."""
        if self._scene is not None:
            self._scene.flush(self.rec, _time_columns)

    def log_correction(self, event: StepEvent) -> None:
        """Queue the correction's text line, its mark on the maps and its learning rate.

        They are sent in batches with the maps (after every ``map_every`` corrections, and at every episode's
        end), each row still stamped with its own step.
        """
        update = event.update
        maps = self._maps
        pixel = maps.grid.pixels(event.state[None])[0]
        wall = time.perf_counter() - self._started
        for j in np.flatnonzero(event.h):
            h = int(event.h[j])
            self._feedback[j].append((pixel, h))
            self._marks_dirty = True
            who = f" [{event.sources[j]}]" if j < len(event.sources) and event.sources[j] else ""
            # One line per action dimension, in that dimension's tab, short enough for its panel: what the
            # teacher said, what the action became, at what rate, and whether it replaced a dictionary point.
            # Numbered from 1, as the progress lines and the summary number them.
            self._events[j].append((event.step, event.episode, wall,
                                    f"ep {event.episode + 1} t {event.t + 1}: {'+1 more' if h > 0 else '−1 less'}"
                                    f"{who}, {event.action.action[j]:+.2f} → {update.target[j]:+.2f}, "
                                    f"r {update.rate[j]:.2f}" + (", replacing" if update.replaced[j] else "")))
        r_max = self._learner.learning_rate_range()[1]
        rates = np.asarray(update.rate, dtype=np.float64)
        normalised = rates / r_max if r_max > 0 else rates
        self._corrections.append((event.step, event.episode, wall, normalised))
        if math.isfinite(update.credit_delay):
            # How far back this correction went: the teacher's delay as the learner has it (found by itself
            # with credit_auto, so the plot is its estimate over the session), plus the preset's lead.
            self._credit.append((event.step, event.episode, wall, float(update.credit_delay)))

    def log_feedback(self) -> None:
        """Send the queued corrections (text lines and learning rates) and this episode's marks on the maps."""
        self.log_marks()
        for j, events in enumerate(self._events):
            if events:
                steps, episodes, wall, texts = zip(*events, strict=True)
                self.rec.send_columns(f"events/feedback/a{j}", indexes=_time_columns(steps, episodes, wall),
                                      columns=rr.TextLog.columns(text=list(texts)))
        self._events = [[] for _ in self._events]
        if not self._corrections:
            return
        steps, episodes, wall, rates = zip(*self._corrections, strict=True)
        self._corrections = []
        self.rec.send_columns("curves/learning_rate", indexes=_time_columns(steps, episodes, wall),
                              columns=rr.Scalars.columns(scalars=np.array(rates)))
        if self._credit:
            steps, episodes, wall, delays = zip(*self._credit, strict=True)
            self._credit = []
            self.rec.send_columns("curves/credit_delay", indexes=_time_columns(steps, episodes, wall),
                                  columns=rr.Scalars.columns(scalars=np.array(delays, dtype=np.float64)))

    def log_marks(self) -> None:
        """This episode's corrections as green (+1) and red (−1) marks over the maps, if new ones came."""
        if not self._marks_dirty:
            return
        self._marks_dirty = False
        for j, marks in enumerate(self._feedback):
            if marks:
                points = np.array([p for p, _ in marks])
                colors = [PLUS if s > 0 else MINUS for _, s in marks]
                self.rec.log(f"maps/feedback/a{j}", rr.Points2D(points, colors=colors, radii=0.9))

    def log_episodes(self) -> None:
        """The queued episodes' return, corrections and dictionary size, as columns."""
        if not self._episodes:
            return
        steps, episodes, wall, returns, corrections, sizes = zip(*self._episodes, strict=True)
        self._episodes = []
        indexes = _time_columns(steps, episodes, wall)
        self.rec.send_columns("curves/return", indexes=indexes, columns=rr.Scalars.columns(scalars=np.array(returns)))
        self.rec.send_columns("curves/corrections", indexes=indexes,
                              columns=rr.Scalars.columns(scalars=np.array(corrections)))
        self.rec.send_columns("curves/dictionary_size", indexes=indexes,
                              columns=rr.Scalars.columns(scalars=np.array(sizes)))

    def log_query_probability(self) -> None:
        """The per-step query probabilities, sent as columns (one message per batch, not per step)."""
        if not self._query:
            return
        steps, episodes, wall, values = zip(*self._query, strict=True)
        self._query = []
        self.rec.send_columns("curves/query_probability", indexes=_time_columns(steps, episodes, wall),
                              columns=rr.Scalars.columns(scalars=np.array(values, dtype=np.float64)))

    def log_maps(self) -> None:
        """Policy, uncertainty and learning-rate maps with trajectory and dictionary overlays.

        Maps whose grids are not all current yet (a learner that follows shared factors: ``LearnerMaps.ready``)
        wait: they stay due, and are drawn at the next chance.
        """
        if self._maps is None:
            return
        frames = self._maps.frames(force_human=True)
        self._maps_waiting = frames is None
        if frames is None:
            self._maps_dirty = True
            return
        self._stamp()
        self.log_marks()
        self.send_columns()
        self._since_map = 0
        self._maps_dirty = False
        self.map_states += 1
        maps = self._maps
        learner = self._learner
        for j, frame in enumerate(frames):
            lo, hi = float(learner.action_low[j]), float(learner.action_high[j])
            scales = self.map_scales(j)
            images = {"policy": frame.policy}
            if frame.human_std is not None:
                images.update(policy_uncertainty=frame.policy_std, human_uncertainty=frame.human_std,
                              learning_rate=frame.learning_rate, human_state_action=frame.state_action)
            for kind, image in images.items():
                scale = scales[kind]
                if kind != "policy":  # σ and r: narrowed to what the map holds when it would look one colour
                    scale = scale.fit(image)
                    self.log_bar_labels(kind, j, scale)
                # Half-precision floats: a map's colours need no more, and a recording holds hundreds of maps.
                self.rec.log(f"maps/{kind}/a{j}", rr.DepthImage(scale.display(image).astype(np.float16),
                                                               colormap=scale.colormap, depth_range=scale.depth_range))
            if frame.human_std is not None:
                size = maps.grid.size
                ys = (hi - frame.policy_curve) / (hi - lo) * (maps.action_rows - 1) + 0.5
                xs = np.arange(size) + 0.5
                self.rec.log(f"maps/human_state_action/a{j}/policy", rr.LineStrips2D(
                    [np.column_stack([xs, ys])], colors=[TRAJECTORY], radii=0.35))
            dictionary = self._dictionary_states(j)
            if dictionary is not None:
                self.rec.log(f"maps/dictionary/a{j}", rr.Points2D(maps.grid.pixels(dictionary), colors=[DICTIONARY],
                                                                  radii=0.45))
        if len(self._trajectory) > 1:
            strips = _unwrapped(maps.grid.pixels(np.array(self._trajectory)), maps.grid.size)
            self.rec.log("maps/trajectory", rr.LineStrips2D(strips, colors=[TRAJECTORY], radii=0.25))
        self.rec.log("curves/dictionary_size", rr.Scalars([float(learner.dictionary_size())]))

    # ------------------------------------------------------------------ helpers
    def _dictionary_states(self, j: int) -> np.ndarray | None:
        if not self._learner.has_gp_maps:
            return None
        return np.asarray(self._learner.policies[j].inputs)

    def _action_names(self, k: int) -> list[str]:
        return action_names(self.spec, k)

    def _stamp(self) -> None:
        if self._pending_time is not None:
            self._set_time(*self._pending_time)
            self._pending_time = None

    def _set_time(self, step: int | None, episode: int) -> None:
        if step is not None:
            self.rec.set_time("step", sequence=step)
        self.rec.set_time("episode", sequence=episode)
        self.rec.set_time("wall", duration=time.perf_counter() - self._started)


def _pad(size: int) -> float:
    """The margin (in map pixels) between a map's edges and its tick labels and titles."""
    return max(2.5, size / 16)


def _bar_columns(size: int) -> int:
    """How many map pixels wide a colour bar is."""
    return max(2, round(size / 20))


def _tick_texts(values: list[float]) -> list[str]:
    """A colour bar's values to three significant digits, or as many more (up to six) as tell them apart."""
    for digits in range(3, 7):
        texts = [f"{value:.{digits}g}" for value in values]
        if len(set(texts)) == len(set(values)):
            break
    return texts


def _unwrapped(pixels: np.ndarray, size: int) -> list[np.ndarray]:
    """A path over the map as strips, cut where it jumps by more than half the map between two steps.

    Such a jump is an angle wrapping from −π to π (Pendulum's θ), not motion: drawn, it would cross the map.
    """
    jumps = np.flatnonzero(np.abs(np.diff(pixels, axis=0)).max(axis=1) > size / 2) + 1
    return [strip for strip in np.split(pixels, jumps) if len(strip) > 1]


def _time_columns(steps: tuple, episodes: tuple, wall: tuple) -> list[rr.TimeColumn]:
    """The three timelines of a batch of rows, as numpy arrays (Python sequences convert far slower)."""
    return [rr.TimeColumn("step", sequence=np.array(steps, dtype=np.int64)),
            rr.TimeColumn("episode", sequence=np.array(episodes, dtype=np.int64)),
            rr.TimeColumn("wall", duration=np.array(wall, dtype=np.float64))]
