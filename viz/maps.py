"""The learner evaluated over a fixed 2-D slice of the state space: what the dashboard's maps show.

The slice spans two view coordinates of the env's preset (others held at ``EnvSpec.slice_base``) and
stays fixed for a session, so the policy's mean and σ_p on it are maintained by the GPs themselves
(``OnlineGP.track``) in O(N·M) per correction. σ_h(s, P(s)) cannot be tracked (its inputs move with the
policy), so it is computed exactly on every other grid point, no more often than a time budget allows. Under a
memory budget the grids thin out as the dictionaries grow (``LearnerMaps``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["MAP_MEMORY", "LearnerMaps", "MapFrame", "SliceGrid"]

MAP_MEMORY = 128 << 20
"""The dashboard's budget for the maps' tracked grids, in bytes (``LearnerMaps``): beyond it they thin out (every
other point), which large dictionaries reach (64 × 64 maps of 3000-point policies and 5000-point human models
would take 320 MB; 1000-point ones take 90 MB)."""


class SliceGrid:
    """A size × size grid over two view coordinates; row 0 is the top (the largest second coordinate).

    Args:
        spec: the environment's ``EnvSpec`` (slice dims, range, view ↔ observation maps).
        view_dim: how many view coordinates the env has.
        size: points per side.
        base: the view coordinates the other dimensions are held at (None: the spec's ``slice_base``, or 0).
    """

    def __init__(self, spec: object, view_dim: int, size: int, base: np.ndarray | None = None) -> None:
        self.spec = spec
        self.size = int(size)
        self.dims = spec.slice_dims
        (self.lo0, self.hi0), (self.lo1, self.hi1) = spec.slice_range
        if base is None:
            base = np.zeros(view_dim) if spec.slice_base is None else spec.slice_base
        base = np.asarray(base, dtype=np.float64).copy()
        self.base = base
        u = np.linspace(self.lo0, self.hi0, self.size)
        v = np.linspace(self.hi1, self.lo1, self.size)
        vv, uu = np.meshgrid(v, u, indexing="ij")
        view = np.tile(base, (self.size * self.size, 1))
        # With a one-dimensional state both axes name the same coordinate: it varies along the rows' axis.
        view[:, self.dims[1]] = vv.ravel()
        view[:, self.dims[0]] = uu.ravel()
        self.view = view
        self.states = np.asarray(spec.from_view(view), dtype=np.float64)
        self.axis_u = u

    def pixels(self, states: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(M, 2)`` of observations ``(M, d)`` over the map image (pixel centres)."""
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        if states.shape[0] == 0:
            return np.empty((0, 2))
        view = np.asarray(self.spec.to_view(states))
        u, v = view[:, self.dims[0]], view[:, self.dims[1]]
        x = (u - self.lo0) / (self.hi0 - self.lo0) * (self.size - 1) + 0.5
        y = (self.hi1 - v) / (self.hi1 - self.lo1) * (self.size - 1) + 0.5
        return np.column_stack([x, y])

    def coarse_index(self) -> np.ndarray:
        """Indices of every other row and column (the grid on which σ_h is computed)."""
        idx = np.arange(self.size * self.size).reshape(self.size, self.size)
        return idx[::2, ::2].ravel()


@dataclass(frozen=True)
class MapFrame:
    """All maps of one action dimension, as ``(size, size)`` float32 arrays (NaN where not applicable)."""

    policy: np.ndarray
    policy_std: np.ndarray
    human_std: np.ndarray | None
    learning_rate: np.ndarray | None
    state_action: np.ndarray | None
    policy_curve: np.ndarray


class LearnerMaps:
    """Keeps a learner's maps over a slice; works for GPC (all maps) and for learners with only a policy.

    A GP's maps are tracked grids (``OnlineGP.track``): every grid point holds N numbers, so their memory grows
    with the dictionaries. With a ``memory`` budget they are tracked on every ``stride``-th point of the slice
    (1, 2, 4, …) so that they fit it, and drawn at the full size as blocks: the grids thin out, by keeping every
    other point of those they have (nothing is solved again), before their memory grows past the budget.

    Args:
        learner: the learner; GPC exposes ``policies`` and ``human_models`` (``OnlineGP`` each).
        spec: the env's ``EnvSpec``.
        size: grid points per side.
        human_budget: the largest fraction of wall time the σ_h map may take (it is recomputed from scratch).
        base: the view coordinates off the slice are held at (None: the spec's).
        memory: the most bytes the tracked grids may take (None: no limit).
    """

    def __init__(self, learner: object, spec: object, size: int = 64, human_budget: float = 0.03,
                 base: np.ndarray | None = None, memory: int | None = None) -> None:
        self.learner = learner
        self.spec = spec
        obs_dim = int(learner.observation_dim)
        self.view_dim = np.asarray(spec.to_view(np.zeros((1, obs_dim)))).shape[1]
        self.grid = SliceGrid(spec, self.view_dim, size, base)
        self.k = learner.action_low.size
        self.is_gp = bool(learner.has_gp_maps)
        self.human_budget = float(human_budget)
        self.memory = None if memory is None else int(memory)
        self._human_cache: list[np.ndarray | None] = [None] * self.k
        self._human_due = 0.0
        self.human_seconds = 0.0
        # σ_h(s, P(s)) on the coarse grid as last computed and the actions it was computed at; each human model
        # keeps σ at those (s, a) current itself (a σ-only ``TrackedGrid``, O(N·M) per change), and a refresh
        # solves only the points whose action P(s) moved.
        self._human_coarse: list[np.ndarray | None] = [None] * self.k
        self._human_actions: list[np.ndarray | None] = [None] * self.k
        self._human_tracks: list = [None] * self.k
        self._human_refreshes = 0
        self.human_points_solved = 0
        # The state-action slice: the first slice coordinate against the action, others at the base.
        line_view = np.tile(self.grid.base, (size, 1))
        line_view[:, self.grid.dims[0]] = self.grid.axis_u
        self.line_states = np.asarray(spec.from_view(line_view), dtype=np.float64)
        # Half as many action levels as state points: the view stays readable and its grid, which the human
        # model (the larger GP) keeps current on every correction, costs half as much.
        self.action_rows = max(2, size // 2)
        self.action_axes = [
            np.linspace(learner.action_high[j], learner.action_low[j], self.action_rows) for j in range(self.k)
        ]
        self.stride = 1
        if self.is_gp and self.memory is not None:
            while self.stride < size // 4 and self._bytes(self.stride) > self.memory:
                self.stride *= 2
        self._index()
        self._tracked: list = []
        if self.is_gp:
            for j in range(self.k):
                policy = learner.policies[j]
                line = self.line_states[self._line]
                z = np.column_stack([np.tile(line, (self._levels.size, 1)),
                                     np.repeat(self.action_axes[j][self._levels], line.shape[0])])
                self._tracked.append((
                    policy.track(self.grid.states[self._fine]),
                    policy.track(line),
                    learner.human_models[j].track(z, with_mean=False),
                ))

    def _index(self) -> None:
        """The points tracked at the current stride: the fine grid's, the line's, the action levels', σ_h's."""
        size, s = self.grid.size, self.stride
        full = np.arange(size * size).reshape(size, size)
        self._fine_shape = full[::s, ::s].shape
        self._fine = full[::s, ::s].ravel()
        self._line = np.arange(size)[::s]
        self._levels = np.arange(self.action_rows)[::s]
        # σ_h on every other point of the fine grid (twice the stride): its points move with the policy and are
        # solved again, so it costs what the fine grid would cost per point moved.
        self._coarse_in_fine = np.arange(self._fine.size).reshape(self._fine_shape)[::2, ::2].ravel()
        self._coarse_shape = full[:: 2 * s, :: 2 * s].shape
        self._coarse = self._fine[self._coarse_in_fine]

    def _bytes(self, stride: int) -> int:
        """The memory the tracked grids take at a stride, at the GPs' sizes now."""
        size = self.grid.size
        side, levels, coarse = (len(range(0, n, step)) for n, step in
                                ((size, stride), (self.action_rows, stride), (size, 2 * stride)))
        fine = side * side + side
        human = side * levels + coarse * coarse
        return sum(8 * len(p) * fine + 4 * len(h) * human
                   for p, h in zip(self.learner.policies, self.learner.human_models, strict=True))

    @property
    def nbytes(self) -> int:
        """The memory the tracked grids take now."""
        grids = [g for track in self._tracked for g in track] + [t for t in self._human_tracks if t is not None]
        return sum(g.nbytes for g in grids)

    def close(self) -> None:
        """Stop the GPs from maintaining this object's grids."""
        for j, track in enumerate(self._human_tracks):
            if track is not None:
                self.learner.human_models[j].untrack(track)
        self._human_tracks = [None] * self.k
        if self.is_gp:
            for j, (fine, line, sa) in enumerate(self._tracked):
                self.learner.policies[j].untrack(fine)
                self.learner.policies[j].untrack(line)
                self.learner.human_models[j].untrack(sa)
        self._tracked = []

    def ready(self) -> bool:
        """Whether every grid is current (a grid of a learner that follows shared factors may still be solving)."""
        return all(g.complete() for track in self._tracked for g in track)

    def frames(self, force_human: bool = False) -> list[MapFrame] | None:
        """The maps of every action dimension now, or None while the grids are not all current (see ``ready``)."""
        size = self.grid.size
        shape = (size, size)
        if not self.is_gp:
            mean = np.asarray(self.learner.predict_policy(self.grid.states)[0])
            curve = np.asarray(self.learner.predict_policy(self.line_states)[0])
            nan = np.full(shape, np.nan, dtype=np.float32)
            return [MapFrame(mean[:, j].reshape(shape).astype(np.float32), nan, None, None, None,
                             curve[:, j].astype(np.float32)) for j in range(self.k)]
        self._fit_memory()
        if not self.ready():
            return None
        now = time.perf_counter()
        refresh_human = force_human or now >= self._human_due or any(h is None for h in self._human_cache)
        if refresh_human:
            self._refresh_human()
            self._human_due = time.perf_counter() + self.human_seconds / max(self.human_budget, 1e-6)
            if any(h is None for h in self._human_cache):
                return None
        out = []
        cfg = self.learner.config
        s = self.stride
        for j, (fine, line, sa) in enumerate(self._tracked):
            low, high = self.learner.action_low[j], self.learner.action_high[j]
            mean = _spread(np.clip(fine.mean, low, high).reshape(self._fine_shape), s, shape)
            std_p = _spread(fine.std.reshape(self._fine_shape), s, shape)
            human = self._human_cache[j]
            # The ablation's constant rate is what a correction would use there.
            rate = np.full(shape, cfg.fixed_rate) if not cfg.adaptive_rate else std_p + human + cfg.constant_rate
            out.append(MapFrame(
                policy=mean.astype(np.float32),
                policy_std=std_p.astype(np.float32),
                human_std=human.astype(np.float32),
                learning_rate=rate.astype(np.float32),
                state_action=_spread(sa.std.reshape(self._levels.size, self._line.size), s,
                                     (self.action_rows, size)).astype(np.float32),
                policy_curve=np.repeat(np.clip(line.mean, low, high), s)[:size].astype(np.float32),
            ))
        return out

    def _fit_memory(self) -> None:
        """Thin the grids out (every other point of each) while they take more than the memory budget."""
        while (self.memory is not None and self.is_gp and self.stride < self.grid.size // 4
               and self.nbytes > self.memory):
            old_fine, old_coarse = self._fine_shape, self._coarse_shape
            old_levels, old_line = self._levels.size, self._line.size
            self.stride *= 2
            self._index()
            keep_fine = np.arange(old_fine[0] * old_fine[1]).reshape(old_fine)[::2, ::2].ravel()
            keep_line = np.arange(old_line)[::2]
            keep_sa = np.arange(old_levels * old_line).reshape(old_levels, old_line)[::2, ::2].ravel()
            keep_coarse = np.arange(old_coarse[0] * old_coarse[1]).reshape(old_coarse)[::2, ::2].ravel()
            for fine, line, sa in self._tracked:
                fine.keep(keep_fine)
                line.keep(keep_line)
                sa.keep(keep_sa)
            for j, track in enumerate(self._human_tracks):
                if track is not None:
                    track.keep(keep_coarse)
                    self._human_coarse[j] = self._human_coarse[j][keep_coarse]
                    self._human_actions[j] = self._human_actions[j][keep_coarse]
                    self._human_cache[j] = _spread(self._human_coarse[j].reshape(self._coarse_shape),
                                                   2 * self.stride, (self.grid.size, self.grid.size))

    def _refresh_human(self) -> None:
        """σ_h(s, P(s)) on every other point of the policy's grid.

        Each human model keeps σ current at the (s, a) pairs it was last read at (a σ-only tracked grid: every
        change of the model costs O(N·M), exact to float32); a refresh moves to the policy's current action
        only the points where it moved by more than ``_MOVED`` of its range, and solves those (O(N²) each).
        Every ``_FULL_EVERY``-th refresh moves every point whose action changed at all, so the small moves
        below ``_MOVED`` never accumulate. A grid of a learner that follows shared factors moves the points it
        can solve now; the others keep σ_h at their last action, exact for it, and move at a later refresh.
        """
        started = time.perf_counter()
        size = self.grid.size
        coarse_states = self.grid.states[self._coarse]
        self._human_refreshes += 1
        full_due = self._human_refreshes % _FULL_EVERY == 1
        for j, (fine, _, _) in enumerate(self._tracked):
            gp = self.learner.human_models[j]
            low, high = self.learner.action_low[j], self.learner.action_high[j]
            actions = np.clip(fine.mean[self._coarse_in_fine], low, high)
            track = self._human_tracks[j]
            if track is None:
                track = self._human_tracks[j] = gp.track(np.column_stack([coarse_states, actions]),
                                                         with_mean=False)
                self._human_actions[j] = actions
                self.human_points_solved += actions.size
            if not track.complete():
                continue
            kept = self._human_actions[j]
            moved = np.flatnonzero(np.abs(actions - kept) > (0.0 if full_due else _MOVED * (high - low)))
            if moved.size:
                moved = track.move(moved, np.column_stack([coarse_states[moved], actions[moved]]))
                kept = kept.copy()
                kept[moved] = actions[moved]
                self.human_points_solved += int(moved.size)
            std = track.std
            self._human_coarse[j], self._human_actions[j] = std, kept
            self._human_cache[j] = _spread(std.reshape(self._coarse_shape), 2 * self.stride, (size, size))
        self.human_seconds = time.perf_counter() - started


def _spread(values: np.ndarray, factor: int, shape: tuple[int, int]) -> np.ndarray:
    """A map of every ``factor``-th point drawn at ``shape``: each value fills its factor × factor block."""
    if factor > 1:
        values = np.repeat(np.repeat(values, factor, axis=0), factor, axis=1)
    return values[: shape[0], : shape[1]]


# σ_h(s, P(s)) is re-solved where P(s) moved by more than this fraction of the action's range (a colour step of
# the policy map is about 1/256), and wherever it moved at all on every _FULL_EVERY-th refresh.
_MOVED = 1e-3
_FULL_EVERY = 25
