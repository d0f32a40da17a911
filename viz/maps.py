"""The learner evaluated over a fixed 2-D slice of the state space: what the dashboard's maps show.

The slice spans two view coordinates of the env's preset (others held at ``EnvSpec.slice_base``) and
stays fixed for a session, so the policy's mean and σ_p on it are maintained by the GPs themselves
(``OnlineGP.track``) in O(N·M) per correction. σ_h(s, P(s)) cannot be tracked (its inputs move with the
policy), so it is computed exactly on every other grid point, no more often than a time budget allows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["LearnerMaps", "MapFrame", "SliceGrid"]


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

    Args:
        learner: the learner; GPC exposes ``policies`` and ``human_models`` (``OnlineGP`` each).
        spec: the env's ``EnvSpec``.
        size: grid points per side.
        human_budget: the largest fraction of wall time the σ_h map may take (it is recomputed from scratch).
        base: the view coordinates off the slice are held at (None: the spec's).
    """

    def __init__(self, learner: object, spec: object, size: int = 64, human_budget: float = 0.03,
                 base: np.ndarray | None = None) -> None:
        self.learner = learner
        self.spec = spec
        obs_dim = int(learner.observation_dim)
        self.view_dim = np.asarray(spec.to_view(np.zeros((1, obs_dim)))).shape[1]
        self.grid = SliceGrid(spec, self.view_dim, size, base)
        self.k = learner.action_low.size
        self.is_gp = bool(learner.has_gp_maps)
        self.human_budget = float(human_budget)
        self._coarse = self.grid.coarse_index()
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
        self._tracked: list = []
        if self.is_gp:
            for j in range(self.k):
                policy = learner.policies[j]
                z = np.column_stack([
                    np.tile(self.line_states, (self.action_rows, 1)), np.repeat(self.action_axes[j], size)
                ])
                self._tracked.append((
                    policy.track(self.grid.states),
                    policy.track(self.line_states),
                    learner.human_models[j].track(z, with_mean=False),
                ))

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

    def frames(self, force_human: bool = False) -> list[MapFrame]:
        """The maps of every action dimension now."""
        size = self.grid.size
        shape = (size, size)
        if not self.is_gp:
            mean = np.asarray(self.learner.predict_policy(self.grid.states)[0])
            curve = np.asarray(self.learner.predict_policy(self.line_states)[0])
            nan = np.full(shape, np.nan, dtype=np.float32)
            return [MapFrame(mean[:, j].reshape(shape).astype(np.float32), nan, None, None, None,
                             curve[:, j].astype(np.float32)) for j in range(self.k)]
        now = time.perf_counter()
        refresh_human = force_human or now >= self._human_due
        if refresh_human:
            self._refresh_human()
            self._human_due = time.perf_counter() + self.human_seconds / max(self.human_budget, 1e-6)
        out = []
        cfg = self.learner.config
        for j, (fine, line, sa) in enumerate(self._tracked):
            low, high = self.learner.action_low[j], self.learner.action_high[j]
            mean = np.clip(fine.mean, low, high)
            std_p = fine.std
            human = self._human_cache[j]
            if not cfg.adaptive_rate:  # the ablation's constant rate: that is what a correction would use
                rate = np.full(shape, cfg.fixed_rate)
            else:
                rate = std_p.reshape(shape) + human + cfg.constant_rate if human is not None else None
            out.append(MapFrame(
                policy=mean.reshape(shape).astype(np.float32),
                policy_std=std_p.reshape(shape).astype(np.float32),
                human_std=None if human is None else human.astype(np.float32),
                learning_rate=None if rate is None else rate.astype(np.float32),
                state_action=sa.std.reshape(self.action_rows, size).astype(np.float32),
                policy_curve=np.clip(line.mean, low, high).astype(np.float32),
            ))
        return out

    def _refresh_human(self) -> None:
        """σ_h(s, P(s)) on every other grid point.

        Each human model keeps σ current at the (s, a) pairs it was last read at (a σ-only tracked grid: every
        change of the model costs O(N·M), exact to float32); a refresh moves to the policy's current action
        only the points where it moved by more than ``_MOVED`` of its range, and solves those (O(N²) each).
        Every ``_FULL_EVERY``-th refresh moves every point whose action changed at all, so the small moves
        below ``_MOVED`` never accumulate.
        """
        started = time.perf_counter()
        size = self.grid.size
        coarse_states = self.grid.states[self._coarse]
        half = (size + 1) // 2
        self._human_refreshes += 1
        full_due = self._human_refreshes % _FULL_EVERY == 1
        for j, (fine, _, _) in enumerate(self._tracked):
            gp = self.learner.human_models[j]
            low, high = self.learner.action_low[j], self.learner.action_high[j]
            actions = np.clip(fine.mean[self._coarse], low, high)
            track = self._human_tracks[j]
            if track is None:
                track = self._human_tracks[j] = gp.track(np.column_stack([coarse_states, actions]),
                                                         with_mean=False)
                kept = actions
                self.human_points_solved += actions.size
            else:
                kept = self._human_actions[j]
                moved = np.abs(actions - kept) > (0.0 if full_due else _MOVED * (high - low))
                if moved.any():
                    kept = kept.copy()
                    kept[moved] = actions[moved]
                    track.move(np.flatnonzero(moved), np.column_stack([coarse_states[moved], actions[moved]]))
                    self.human_points_solved += int(moved.sum())
            std = track.std
            self._human_coarse[j], self._human_actions[j] = std, kept
            square = std.reshape(half, half)
            self._human_cache[j] = np.repeat(np.repeat(square, 2, axis=0), 2, axis=1)[:size, :size]
        self.human_seconds = time.perf_counter() - started


# σ_h(s, P(s)) is re-solved where P(s) moved by more than this fraction of the action's range (a colour step of
# the policy map is about 1/256), and wherever it moved at all on every _FULL_EVERY-th refresh.
_MOVED = 1e-3
_FULL_EVERY = 25
