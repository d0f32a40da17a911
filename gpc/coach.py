"""COACH, the paper's baseline (Celemin and Ruiz-del-Solar, 2015): an RBF policy taught by corrective feedback.

The policy P_j(s) = θ_jᵀφ(s) and the human model H_j(s) = ψ_jᵀφ(s) of each action dimension j share one
feature vector φ(s): normalized Gaussian memberships on a fixed grid of RBF centres (Sec. II-A of the paper,
Alg. 1; the grid and its normalisation follow COACH-gym, github.com/rperezdattari/COACH-gym). A correction
h_j moves θ_j by α·e·h_j·φ(s) with the learning rate α = |H_j(s)| + c_c, so consistent feedback in a region
speeds learning up there and alternating feedback slows it down.

The grid is a Cartesian product of per-dimension centres, so the normalized memberships factorise:
φ(s) = u_1(s_1) ⊗ … ⊗ u_D(s_D) with u_d the normalized 1-D memberships of dimension d. The number of
features is the product of the centres per dimension: it grows exponentially with the state dimension,
which is what makes COACH hard to set up beyond a few dimensions (the paper's Lunar Lander result).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gpc.learner import BoundedLearner, PolicyFileError
from gpc.protocols import Action, Update
from gpc.settings import Boolean, Integer, Options, Real, SettingError, Settings, Vector, replace, setting

__all__ = ["FEATURE_MAPS", "MAX_FEATURES", "Coach", "CoachConfig", "default_config"]

MAX_FEATURES = 1_000_000
"""The largest grid a ``CoachConfig`` accepts: θ and ψ take 16 bytes per feature and action dimension."""


def _identity_features(states: np.ndarray) -> np.ndarray:
    return states


def _pendulum_angle_features(states: np.ndarray) -> np.ndarray:
    # Pendulum-v1 observes (cos θ, sin θ, θ̇); the grid is over (θ, θ̇) with θ = atan2(sin, cos) in [-π, π].
    return np.column_stack([np.arctan2(states[:, 1], states[:, 0]), states[:, 2]])


FEATURE_MAPS: dict[str, tuple[Callable[[np.ndarray], np.ndarray], int | None]] = {
    "identity": (_identity_features, None),
    "pendulum_angle": (_pendulum_angle_features, 3),
}
"""Named maps from observations ``(M, d)`` to the grid's coordinates ``(M, D)``, with the ``d`` they need
(None: any, and D = d). Named, not callables, so that a config stays serialisable."""


_RATE = Real(0.0, None)


@dataclass(frozen=True)
class CoachConfig(Settings):
    """Hyper-parameters of COACH: the RBF grid and the three rates of Alg. 1 (presets in ``gpc.presets``).

    Each field declares its constraint and meaning (``gpc.settings``); ``__post_init__`` adds the checks that
    span fields (one value per grid coordinate, low < high, the grid's size).
    """

    centers_per_dim: tuple[int, ...] = setting((5,), Vector(Integer(1)), "RBF centres along each grid coordinate; "
                                               "the grid has their product of features")
    low: tuple[float, ...] = setting((-1.0,), Vector(Real()), "the first centre along each grid coordinate")
    high: tuple[float, ...] = setting((1.0,), Vector(Real()), "the last centre along each grid coordinate (a "
                                      "coordinate with one centre has it midway)")
    width: float | tuple[float, ...] = setting(
        1.0, Vector(Real(0.0, None, low_open=True), scalar=True),
        "σ of the Gaussian memberships as a multiple of the centre spacing (COACH-gym: 1), one value or one per "
        "coordinate; narrow RBFs learn locally, wide ones generalise")
    error_magnitude: float = setting(1.0, _RATE, "e, the policy learning rate: the size of the assumed action "
                                     "error in action units (Alg. 1, line 11)")
    human_rate: float = setting(0.3, _RATE, "β, the human model's learning rate (Alg. 1, line 8)")
    constant_rate: float = setting(0.05, _RATE, "c_c, the constant part of the learning rate α = |H| + c_c "
                                   "(Alg. 1, line 10)")
    max_rate: float = setting(1.0, Real(0.0, None, low_open=True), "the cap on α (COACH-gym caps it at 1)")
    rate_from_updated_model: bool = setting(
        False, Boolean(), "false (Alg. 1): α uses H(s) from line 7, before the human model's update; true: H(s) "
        "recomputed after it, as COACH-gym does (they differ by β·(h − H)·‖φ‖²)")
    credit_assignment: int = setting(
        0, Integer(0), "how many recent steps a correction is credited to (0: off, the paper's setting); when on, "
        "φ in the update is the average over those steps (COACH's credit assigner; COACH-gym uses 10)")
    credit_delay: int = setting(
        0, Integer(0), "how many of the most recent steps the credited window skips (the reaction delay in steps; "
        "COACH-gym uses 5): the window is steps t − delay − credit_assignment + 1 … t − delay")
    to_features: str = setting("identity", Options(tuple(FEATURE_MAPS)),
                               "the map from observations to grid coordinates: identity, or pendulum_angle "
                               "(Pendulum-v1's (cos θ, sin θ, θ̇) → (θ, θ̇))")

    def __post_init__(self) -> None:
        super().__post_init__()
        centers, low, high = self.centers_per_dim, self.low, self.high
        if not (len(centers) == len(low) == len(high)):
            raise SettingError(
                "CoachConfig.centers_per_dim, low and high need one value per grid coordinate, got "
                f"{len(centers)}, {len(low)} and {len(high)} values"
            )
        for d, (lo, hi) in enumerate(zip(low, high, strict=True)):
            if not lo < hi:
                raise SettingError(f"CoachConfig: grid coordinate {d} needs low < high, got {lo} and {hi}")
        if isinstance(self.width, tuple) and len(self.width) != len(centers):
            raise SettingError(
                f"CoachConfig.width needs one value or one per grid coordinate ({len(centers)}), got {len(self.width)}"
            )
        if self.feature_count > MAX_FEATURES:
            raise SettingError(
                f"a COACH grid of {' × '.join(map(str, centers))} = {self.feature_count:,} features exceeds the limit "
                f"of {MAX_FEATURES:,}: the grid grows exponentially with the state dimension; use fewer "
                "centres per dimension (centers_per_dim=...) or GPC, which needs no grid"
            )

    @property
    def grid_dim(self) -> int:
        """D, the number of grid coordinates (the feature map's output dimension)."""
        return len(self.centers_per_dim)

    @property
    def feature_count(self) -> int:
        """N, the number of RBF centres (features): the product of ``centers_per_dim``."""
        return math.prod(self.centers_per_dim)



class Coach(BoundedLearner):
    """The COACH learner (Alg. 1) for any number of action dimensions, with the contract of ``gpc.agent.GPC``.

    Args:
        config: the hyper-parameters; the other arguments are ``BoundedLearner``'s.

    Attributes:
        centers: the RBF centres along each grid coordinate, one ``(n_d,)`` array per coordinate; feature i is
            the centre whose per-coordinate indices are ``np.unravel_index(i, config.centers_per_dim)``.
        policy_weights: θ, ``(k, N)``: the policy of dimension j is P_j(s) = θ_jᵀφ(s) (read-only use).
        human_weights: ψ, ``(k, N)``: the human model H_j(s) = ψ_jᵀφ(s), COACH's estimate of the feedback.
        last_update: the ``Update`` of the latest correction, or None.
        corrections: how many corrections (steps with any h ≠ 0) the learner has taken.
    """

    name = "coach"

    config: CoachConfig

    def _setup(self) -> None:
        config = self.config
        self._to_features, needs = FEATURE_MAPS[config.to_features]
        grid_input = self.observation_dim if needs is None else needs
        if needs is not None and self.observation_dim != needs:
            raise ValueError(
                f"the feature map {config.to_features!r} takes states of dimension {needs}, "
                f"this environment has {self.observation_dim}"
            )
        grid_dim = self._to_features(np.zeros((1, grid_input))).shape[1]
        if grid_dim != config.grid_dim:
            raise ValueError(
                f"the COACH grid has {config.grid_dim} coordinate(s) but the feature map {config.to_features!r} "
                f"gives {grid_dim} for states of dimension {self.observation_dim}: give centers_per_dim, low and "
                f"high {grid_dim} values each"
            )
        widths = np.broadcast_to(np.asarray(config.width, dtype=np.float64), (config.grid_dim,))
        self.centers = tuple(
            np.linspace(lo, hi, n) if n > 1 else np.array([(lo + hi) / 2.0])
            for n, lo, hi in zip(config.centers_per_dim, config.low, config.high, strict=True)
        )
        # σ_d = width · spacing (COACH-gym's `dev`); a lone centre has a constant membership, so any σ will do.
        self._sigmas = tuple(
            float(w * (c[1] - c[0])) if c.size > 1 else 1.0 for w, c in zip(widths, self.centers, strict=True)
        )
        k, n = self.action_dim, config.feature_count
        self.policy_weights = np.zeros((k, n))
        self.human_weights = np.zeros((k, n))
        window = config.credit_delay + config.credit_assignment if config.credit_assignment else 0
        self._trace: deque[np.ndarray] = deque(maxlen=max(window, 1))
        self._last_state: np.ndarray | None = None
        self._last_features: np.ndarray | None = None

    @property
    def remembers_acts(self) -> bool:
        """With the credit assigner on, a correction spreads over the features of the recent acts."""
        return self.config.credit_assignment > 0

    def learning_rate_range(self) -> tuple[float, float]:
        """[min(c_c, cap), cap]: α = min(|H(s)| + c_c, max_rate) (Alg. 1, line 10)."""
        return min(self.config.constant_rate, self.config.max_rate), self.config.max_rate

    def dictionary_size(self) -> int:
        """Policy weights: RBF centres × action dimensions.

        COACH has no dictionary: its policy lives on a fixed grid, so this counterpart of GPC's dictionary
        size is the memory the policy takes (in weights) and never changes while learning.
        """
        return self.config.feature_count * self.action_dim

    # ------------------------------------------------------------------ the algorithm
    def act(self, state: np.ndarray) -> Action:
        """Alg. 1, line 3: a = θᵀφ(s), clipped to the bounds; COACH has no uncertainties (NaN)."""
        s = self._state(state)
        phi = self.features(s)[0]
        self._remember(s, phi)
        action = np.clip(self.policy_weights @ phi, self.action_low, self.action_high)
        nan = np.full(self.action_dim, np.nan)
        return Action(action=action, policy_std=nan, human_std=nan.copy(), query_probability=nan.copy())

    def correct(self, state: np.ndarray, action: np.ndarray, h: np.ndarray) -> Update:
        """Alg. 1, lines 6–12, for each action dimension with h_j ≠ 0.

        ``action`` is checked for its shape only: COACH's update does not depend on the action taken.
        With credit assignment on, φ in the update is the average over the credited recent steps
        (see ``CoachConfig.credit_assignment``) and the ``target`` is still the new action at ``state``.
        """
        s, a, h = self._correction(state, action, h)
        cfg = self.config
        k = self.action_dim
        rate, target = np.full(k, np.nan), np.full(k, np.nan)
        corrected = np.flatnonzero(h)
        if corrected.size:
            phi_s = self._features_of(s)
            phi = self._credited(s, phi_s)
            for j in corrected:
                h_j = float(h[j])
                human = float(self.human_weights[j] @ phi)  # line 7: H(s) = ψᵀφ(s)
                self.human_weights[j] += (cfg.human_rate * (h_j - human)) * phi  # lines 8–9
                # Line 10: α = |H(s)| + c_c with H(s) as computed on line 7, before the human model's update:
                # Alg. 1 computes H once and reuses it. COACH-gym recomputes H after the update (opt in with
                # rate_from_updated_model); the two differ by β·(h − H)·‖φ‖², ‖φ‖² < 1 for normalized memberships.
                if cfg.rate_from_updated_model:
                    human = float(self.human_weights[j] @ phi)
                rate[j] = min(abs(human) + cfg.constant_rate, cfg.max_rate)
                self.policy_weights[j] += (rate[j] * h_j * cfg.error_magnitude) * phi  # lines 11–12
                target[j] = np.clip(self.policy_weights[j] @ phi_s, self.action_low[j], self.action_high[j])
            self.corrections += 1
        update = Update(rate=rate, replaced=np.zeros(k, dtype=bool), index=np.full(k, -1), target=target)
        self.last_update = update
        return update

    def new_episode(self) -> None:
        """Forget the recent steps that credit assignment spreads a correction over.

        The teaching loop calls this at every episode's start, so that the first steps of an episode never
        credit the last ones of the previous episode.
        """
        self._trace.clear()
        self._last_state = self._last_features = None

    # ------------------------------------------------------------------ features and batched queries
    def features(self, states: np.ndarray) -> np.ndarray:
        """φ(s), the normalized RBF memberships at states ``(M, d)``: ``(M, N)``, each row summing to 1.

        Memory is M·N floats; for maps over many states use ``predict_policy``, which never forms φ.
        """
        rows = self._memberships(states)
        phi = rows[0]
        for u in rows[1:]:
            phi = (phi[:, :, None] * u[:, None, :]).reshape(phi.shape[0], -1)
        return phi

    def predict_policy(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P(s) clipped to the bounds at states ``(M, d)``, and a σ_p of NaN (COACH has none): two ``(M, k)``."""
        mean = np.clip(self._contract(self.policy_weights, states), self.action_low, self.action_high)
        return mean, np.full_like(mean, np.nan)

    def predict_human(self, states: np.ndarray) -> np.ndarray:
        """H(s) = ψᵀφ(s), the human model's estimate of the feedback, at states ``(M, d)``: ``(M, k)``."""
        return self._contract(self.human_weights, states)

    def predict_rate(self, states: np.ndarray) -> np.ndarray:
        """The learning rate α(s) = min(|H(s)| + c_c, max_rate) the next correction would use: ``(M, k)``."""
        return np.minimum(np.abs(self.predict_human(states)) + self.config.constant_rate, self.config.max_rate)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> Path:
        """Write config, θ and ψ to ``.npz`` (the credit-assignment trace of recent steps is not kept)."""
        return self._save_with(path, {"policy_weights": self.policy_weights, "human_weights": self.human_weights})

    @classmethod
    def load(cls, path: str | Path) -> Coach:
        """Read a learner written by ``save``; its actions are bit-for-bit those of the saved learner."""
        learner, arrays = cls._load_with(path, ("coach",), CoachConfig, "COACH")
        config = learner.config
        try:
            for name in ("policy_weights", "human_weights"):
                weights = np.asarray(arrays[name], dtype=np.float64)
                expected = (learner.action_dim, config.feature_count)
                if weights.shape != expected:
                    raise ValueError(f"{name} has shape {weights.shape}, the config needs {expected}")
                if not np.isfinite(weights).all():
                    raise ValueError(f"{name} are not all finite")
                setattr(learner, name, weights.copy())
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"{path}: the COACH policy is incomplete or inconsistent ({exc})") from exc
        return learner

    # ------------------------------------------------------------------ internals
    def _memberships(self, states: np.ndarray) -> list[np.ndarray]:
        """The normalized 1-D memberships u_d, one ``(M, n_d)`` array per grid coordinate.

        Normalising per coordinate equals normalising the product over the grid (the grid is a Cartesian
        product). Computed from log-memberships shifted by their maximum, so states far outside the grid
        get the nearest centre's features instead of 0/0.
        """
        S = np.atleast_2d(np.asarray(states, dtype=np.float64))
        if S.shape[1] != self.observation_dim:
            raise ValueError(f"expected states of dimension {self.observation_dim}, got {S.shape[1]}")
        X = self._to_features(S)
        rows = []
        for d, (centers, sigma) in enumerate(zip(self.centers, self._sigmas, strict=True)):
            log_m = -0.5 * ((X[:, d, None] - centers[None, :]) / sigma) ** 2
            m = np.exp(log_m - log_m.max(axis=1, keepdims=True))
            rows.append(m / m.sum(axis=1, keepdims=True))
        return rows

    def _contract(self, weights: np.ndarray, states: np.ndarray) -> np.ndarray:
        """θᵀφ(s) or ψᵀφ(s): ``weights`` ``(k, N)`` at states ``(M, d)`` → ``(M, k)``, one grid coordinate at a time.

        Costs about M·N·k multiply-adds and M·N/n_1·k floats at a time (in chunks), never M·N for φ.
        """
        S = np.atleast_2d(np.asarray(states, dtype=np.float64))
        grid = self.config.centers_per_dim
        tensor = weights.reshape(self.action_dim, *grid)
        chunk = max(1, 2**22 // max(1, weights.size // grid[0]))
        out = np.empty((S.shape[0], self.action_dim))
        for start in range(0, S.shape[0], chunk):
            rows = self._memberships(S[start:start + chunk])
            value = np.tensordot(rows[0], tensor, axes=([1], [1]))  # (m, k, n_2, …, n_D)
            for u in rows[1:]:
                value = np.einsum("mi,mki...->mk...", u, value)
            out[start:start + chunk] = value
        return out

    def _features_of(self, s: np.ndarray) -> np.ndarray:
        """φ(s) of one state, reusing the one ``act`` computed when ``s`` is the state it was last called with."""
        if self._last_state is not None and np.array_equal(s, self._last_state):
            return self._last_features
        return self.features(s)[0]

    def _remember(self, s: np.ndarray, phi: np.ndarray) -> None:
        self._last_state, self._last_features = s.copy(), phi
        if self.config.credit_assignment:
            self._trace.append(phi)

    def _credited(self, s: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """The feature vector a correction at ``s`` updates with: φ(s), or the credit assigner's average.

        The trace holds φ of the states ``act`` was called with, newest last; a correction of a state that was
        not the latest acted one is taken as a new step. The window is the steps of lag credit_delay …
        credit_delay + credit_assignment − 1 (lag 0: the corrected step); at the start of an episode, when the
        trace is shorter than the delay, the oldest remembered step stands in for the window.
        """
        cfg = self.config
        if not cfg.credit_assignment:
            return phi
        if self._last_state is None or not np.array_equal(s, self._last_state):
            self._remember(s, phi)
        steps = list(self._trace)  # oldest first
        end = len(steps) - cfg.credit_delay
        window = steps[max(0, end - cfg.credit_assignment):end] if end > 0 else steps[:1]
        return np.mean(window, axis=0)


_DEFAULT_CENTERS = 5
_UNBOUNDED = 1e6  # observation bounds this large (gymnasium's float32 max for "unbounded") are not an extent


def default_config(env: Any, name: str = "", **overrides: Any) -> CoachConfig:
    """A COACH grid for an environment without a preset, checked for what COACH needs of the env.

    The grid has 5 centres per observation dimension over the observation space's bounds where they are
    finite (and below 1e6 in magnitude), over [-1, 1] elsewhere, with the "identity" feature map.

    Args:
        env: a gymnasium env with a flat ``Box`` observation space and a ``Box`` action space.
        name: the env's name, for messages.
        **overrides: fields of ``CoachConfig`` to change (checked before the default grid is built, which they
            may be there to shrink).
    """
    check_env_spaces(env, name)
    observations = env.observation_space
    for key in overrides:
        if key not in CoachConfig.__dataclass_fields__:
            replace(CoachConfig(), {key: overrides[key]})  # raises the error that lists the known settings
    lows, highs = [], []
    for lo, hi in zip(np.asarray(observations.low, dtype=np.float64), np.asarray(observations.high, dtype=np.float64),
                      strict=True):
        bounded = math.isfinite(lo) and math.isfinite(hi) and max(abs(lo), abs(hi)) < _UNBOUNDED and lo < hi
        lows.append(float(lo) if bounded else -1.0)
        highs.append(float(hi) if bounded else 1.0)
    default = {"centers_per_dim": (_DEFAULT_CENTERS,) * len(lows), "low": tuple(lows), "high": tuple(highs)}
    return CoachConfig(**{**default, **overrides})


def check_env_spaces(env: Any, name: str = "") -> None:
    """Refuse an environment whose states are not a flat Box (COACH's grid) or whose actions are not a Box."""
    observations = getattr(env, "observation_space", None)
    obs_low = getattr(observations, "low", None)
    if obs_low is None or np.ndim(obs_low) != 1:
        raise ValueError(
            f"COACH needs a flat Box of states (a 1-D observation vector) for its RBF grid; {name} has "
            f"observations of type {observations}"
        )
    actions = getattr(env, "action_space", None)
    if getattr(actions, "low", None) is None:
        raise ValueError(f"COACH corrects continuous actions and needs a Box action space; {name} has {actions}")
