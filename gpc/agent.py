"""Gaussian Process Coach: a GP policy taught by corrective feedback (Wout et al., Alg. 2 and Alg. 3).

Per action dimension j there is a policy GP P_j(s) (Matérn kernel) over the dictionary N_p of (state,
corrected action) pairs, and a human model H_j(z) (squared-exponential kernel) over z = (s, a_j) with the
feedback h_j as target. Only σ_h enters the algorithm: it sets the adaptive learning rate (ALR) and the
active-learning query probability.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gpc.credit import DelayEstimate, DelayEstimator
from gpc.gp import OnlineGP
from gpc.kernels import Matern, SquaredExponential
from gpc.learner import BoundedLearner, PolicyFileError
from gpc.protocols import Action, Update
from gpc.scaling import CustomScaling, NormalizedScaling, Scaling
from gpc.settings import Boolean, Integer, Options, Real, Settings, Vector, setting

__all__ = ["GPC", "GPCConfig"]


_POSITIVE = Real(0.0, None, low_open=True, log=True)
_RATE = Real(0.0, None)
_WEIGHTS = Vector(Real(0.0, None, low_open=True), optional=True)


@dataclass(frozen=True)
class GPCConfig(Settings):
    """Hyper-parameters of GPC; the paper's Table II gives them per task (see ``gpc.presets``).

    Each field declares its constraint and meaning where it is defined (``gpc.settings``); ``validate`` checks
    them all, and ``gpc teach --help-settings`` lists them.
    """

    policy_variance: float = setting(0.01, _POSITIVE, "c_p, the signal variance σ²_m of the policy's Matérn kernel")
    policy_lengthscale: float = setting(0.7, _POSITIVE, "l_p, the policy's length-scale (on inputs scaled by the "
                                        "weights)")
    # ν beyond 100 overflows the Bessel-function form of the Matérn kernel (it is then the SE kernel anyway).
    policy_nu: float = setting(1.5, Real(0.0, 100.0, low_open=True), "ν_p, the Matérn smoothness")
    policy_noise: float = setting(1e-3, _POSITIVE, "σ_n of the policy GP; small, so that the policy passes "
                                  "through its dictionary")
    human_variance: float = setting(0.7, _POSITIVE, "c_h, the signal variance of the human model's SE kernel")
    human_lengthscale: float = setting(0.1, _POSITIVE, "l_h, the human model's length-scale")
    human_noise: float = setting(0.1, _POSITIVE, "σ_n of the human model: how much one correction at z lowers "
                                 "σ_h there")
    constant_rate: float = setting(0.01, _RATE, "c_r, the constant part of the adaptive learning rate "
                                   "r = σ_p + σ_h + c_r (eq. 8)")
    adaptive_rate: bool = setting(True, Boolean(), "use the ALR; false uses fixed_rate (the paper's ablation)")
    fixed_rate: float = setting(0.4, _RATE, "r_c, the constant learning rate used when adaptive_rate is false "
                                "(what --no-alr uses)")
    scaling: str = setting("custom", Options(("custom", "normalized")),
                           "custom (GPC-CS, fixed weights) or normalized (GPC-NS, running standard deviations)")
    policy_weights: tuple[float, ...] | None = setting(None, _WEIGHTS, "GPC-CS weights w per state dimension "
                                                       "(null: all ones)")
    human_weights: tuple[float, ...] | None = setting(None, _WEIGHTS, "GPC-CS weights per dimension of "
                                                      "z = (state..., action_j) (null: all ones)")
    sparsify: bool = setting(True, Boolean(), "apply Alg. 3: replace the nearest entry when σ_p is below the "
                             "threshold")
    threshold: float = setting(0.5, _RATE, "σ_thres as a fraction of the policy's prior σ (the paper: ½·√σ²_m)")
    query_gain: float = setting(1.0, _RATE, "c_a, the active-learning gain on σ_h (eq. 9)")
    query_floor: float = setting(0.01, Real(0.0, 1.0), "γ_c, the smallest active-learning query probability")
    max_policy_points: int = setting(3000, Integer(1), "dictionary budget per action dimension; when full, every "
                                     "correction replaces")
    max_human_points: int = setting(5000, Integer(1), "the human model's budget per action dimension; when full, "
                                    "the nearest point is replaced")
    rebuild_tolerance: float = setting(0.05, _RATE, "GPC-NS only: refactorise a GP when a weight has drifted by "
                                       "more than this relative amount (0: every correction, as Alg. 2, line 12)")
    # Credit assignment (TAMER, Knox & Stone 2009; COACH, Celemin & Ruiz-del-Solar 2019): a person's
    # correction reacts to what happened a moment ago, not to the state the agent is in when it arrives.
    credit_delay: int = setting(0, Integer(0, 1000), "credit assignment: a correction is applied to the state "
                                "acted on this many steps earlier (the teacher's reaction delay in steps; 0: off, "
                                "the paper's setting, unless credit_auto)")
    credit_auto: bool = setting(False, Boolean(), "credit assignment at a delay the learner estimates from the "
                                "session (the step of each episode's first correction, gpc.credit); credit_delay "
                                "is then the delay assumed until the estimate rests on credit_auto_episodes "
                                "episodes")
    credit_auto_episodes: int = setting(5, Integer(1, 1000), "with credit_auto, how many episodes' first "
                                        "corrections the estimate must rest on before it replaces credit_delay")
    credit_max_delay: int = setting(60, Integer(1, 1000), "with credit_auto, the largest delay (steps) the "
                                    "estimate considers")
    credit_lead: int = setting(0, Integer(0, 100), "with credit assignment, apply a correction this many steps "
                               "further back than the delay")
    credit_action: str = setting("soft", Options(("now", "then", "capped", "soft")), "with credit assignment, "
                                 "the action corrected at the earlier state: now (what the policy gives it now, "
                                 "moved by r·h), then (the action taken then), capped (now, but never past then + "
                                 "r·h), or soft (now, moved by r·h shrunk by how far the policy has already moved "
                                 "there the way h asks: r²/(r + moved))")



class GPC(BoundedLearner):
    """The GPC learner for any number of action dimensions.

    Args:
        config: the hyper-parameters; the other arguments are ``BoundedLearner``'s.

    Attributes:
        policies: one ``OnlineGP`` per action dimension over states: the policy P_j (read-only use).
        human_models: one ``OnlineGP`` per action dimension over (state, action_j): the human model H_j.
        last_update: the ``Update`` of the latest correction, or None.
        corrections: how many corrections (steps with any h ≠ 0) the learner has taken.
    """

    config: GPCConfig

    def _setup(self) -> None:
        config = self.config
        k, d = self.action_dim, self.observation_dim
        policy_w = self._weights(config.policy_weights, d, "policy_weights")
        human_w = self._weights(config.human_weights, d + 1, "human_weights")
        if config.scaling == "custom":
            self._policy_scaling: Scaling = CustomScaling(policy_w)
            self._human_scalings: list[Scaling] = [CustomScaling(human_w) for _ in range(k)]
        else:
            self._policy_scaling = NormalizedScaling(d, policy_w)
            self._human_scalings = [NormalizedScaling(d + 1, human_w) for _ in range(k)]
        self._policy_weights_used = self._policy_scaling.weights()
        self._human_weights_used = [s.weights() for s in self._human_scalings]
        # Capacities stop at the budgets: a 5000-point human model holds a 5000², not an 8192², factor.
        self.policies = tuple(OnlineGP(self._policy_kernel(), config.policy_noise,
                                       max_size=config.max_policy_points) for _ in range(k))
        self.human_models = tuple(OnlineGP(self._human_kernel(j), config.human_noise,
                                           max_size=config.max_human_points) for j in range(k))
        self.name = "gpc-ns" if config.scaling == "normalized" else "gpc"
        # The states act() was called with and the actions it gave, newest last (credit assignment only).
        reach = max(config.credit_max_delay, config.credit_delay) if config.credit_auto else config.credit_delay
        self._trace: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=reach + config.credit_lead + 1)
        self.delays = DelayEstimator(config.credit_max_delay) if config.credit_auto else None

    has_gp_maps = True

    @property
    def remembers_acts(self) -> bool:
        """With credit assignment a correction goes to a state ``act`` saw some steps before."""
        return self.config.credit_delay > 0 or self.config.credit_auto

    def new_episode(self) -> None:
        """Forget the steps credit assignment reaches back to: a correction never lands in the last episode."""
        self._trace.clear()
        if self.delays is not None:
            self.delays.new_episode()

    @property
    def delay_estimate(self) -> DelayEstimate | None:
        """With ``credit_auto``, what the learner believes the teacher's delay is (None before it knows)."""
        return None if self.delays is None else self.delays.estimate()

    def credit_steps(self) -> int:
        """How many steps back the next correction goes (0 without credit assignment)."""
        cfg = self.config
        found = self.delays.estimate() if cfg.credit_auto else None
        # One episode's first correction comes at the delay plus the time the teacher took to decide: the fit of
        # a few puts the delay too late (on Pendulum 13-14 steps for a 6-step delay after the first episode, which
        # taught a policy that never recovered), so the assumed credit_delay holds until the estimate has more.
        if found is not None and found.episodes >= cfg.credit_auto_episodes:
            return int(round(found.steps)) + cfg.credit_lead
        return cfg.credit_delay + cfg.credit_lead if cfg.credit_delay else 0

    @property
    def threshold(self) -> float:
        """σ_thres = ½·√σ²_m (Alg. 3, with the fraction from the config)."""
        return self.config.threshold * math.sqrt(self.config.policy_variance)

    def dictionary_size(self) -> int:
        """Points in the policy dictionaries, summed over action dimensions."""
        return sum(len(p) for p in self.policies)

    def learning_rate_range(self) -> tuple[float, float]:
        """[c_r, √c_p + √c_h + c_r] with the ALR (σ_p and σ_h never exceed their priors), [r_c, r_c] without."""
        cfg = self.config
        if not cfg.adaptive_rate:
            return float(cfg.fixed_rate), float(cfg.fixed_rate)
        top = math.sqrt(cfg.policy_variance) + math.sqrt(cfg.human_variance) + cfg.constant_rate
        return float(cfg.constant_rate), float(top)

    # ------------------------------------------------------------------ the algorithm
    def act(self, state: np.ndarray) -> Action:
        """Alg. 2, line 3: a = P(s) with σ_p(s), and σ_h at z = (s, a)."""
        s = self._state(state)
        gain, floor = self.config.query_gain, self.config.query_floor
        action, policy_std, human_std, query = [], [], [], []
        # Python floats, not numpy scalars, for the per-dimension arithmetic: this runs on every step.
        for j, (low, high) in enumerate(self._bounds):
            mean, sigma_p = self.policies[j].predict_one(s)
            a_j = min(max(mean, low), high)
            sigma_h = self.human_models[j].predict_one(self._z(s, a_j))[1]
            action.append(a_j)
            policy_std.append(sigma_p)
            human_std.append(sigma_h)
            query.append(min(max(gain * sigma_h + floor, 0.0), 1.0))  # eq. 9
        if self.remembers_acts:
            self._trace.append((s.copy(), np.array(action)))
            if self.delays is not None:
                self.delays.step()
        return Action(action=np.array(action), policy_std=np.array(policy_std), human_std=np.array(human_std),
                      query_probability=np.array(query))

    def correct(self, state: np.ndarray, action: np.ndarray, h: np.ndarray) -> Update:
        """Alg. 2, lines 5–13, with Alg. 3 for the policy's dictionary, for each dimension with h_j ≠ 0."""
        s, a, h = self._correction(state, action, h)
        cfg = self.config
        cap = None
        delay = float("nan")
        if self.remembers_acts:
            if self.delays is not None and h.any():
                self.delays.correction()
            delay = self.credit_steps()
            s, a, cap = self._credited(s, a, delay)
        k = self.action_dim
        rate, target = np.full(k, np.nan), np.full(k, np.nan)
        replaced, index = np.zeros(k, dtype=bool), np.full(k, -1)
        corrected = np.flatnonzero(h)
        threshold = self.threshold
        for j in corrected.tolist():
            policy, human = self.policies[j], self.human_models[j]
            a_j, h_j = float(a[j]), float(h[j])
            low, high = self._bounds[j]
            z = self._z(s, a_j)  # line 6
            sigma_p = policy.predict_one(s)[1]
            sigma_h = human.predict_one(z)[1]  # line 7: only σ_h is used
            r = sigma_p + sigma_h + cfg.constant_rate if cfg.adaptive_rate else cfg.fixed_rate  # line 8
            a_new = a_j + r * h_j  # line 9
            if cap is not None and cfg.credit_action == "soft":
                # The teacher judged the action taken then; where the policy has since moved the way h asks (the
                # corrections of the delay, which the teacher had not seen), the step shrinks as it has moved.
                moved = max(0.0, h_j * (a_j - cap[j]))
                a_new = a_j + h_j * r * r / (r + moved)
            elif cap is not None:  # credit_action "capped": not past what the teacher asked of the action then
                a_new = min(a_new, cap[j] + r) if h_j > 0 else max(a_new, cap[j] - r)
                a_new = max(a_new, a_j) if h_j > 0 else min(a_new, a_j)
            a_new = min(max(a_new, low), high)
            rate[j], target[j] = r, a_new
            # Line 10 with Alg. 3: where the policy is already sure (σ_p < σ_thres), the new action
            # supersedes the most similar entry instead of being averaged with it; a full budget always replaces.
            full = len(policy) >= cfg.max_policy_points
            if len(policy) and ((cfg.sparsify and sigma_p < threshold) or full):
                index[j] = policy.replace(policy.nearest(s), s, a_new)
                replaced[j] = True
            else:
                index[j] = policy.add(s, a_new)
            # Line 11: the human model keeps every correction up to its budget.
            if len(human) >= cfg.max_human_points:
                human.replace(human.nearest(z), z, h_j)
            else:
                human.add(z, h_j)
        if corrected.size:
            self._update_scaling(s, a, corrected)  # line 12 (GPC-NS only)
            self.corrections += 1
        update = Update(rate=rate, replaced=replaced, index=index, target=target, credit_delay=float(delay))
        self.last_update = update
        return update

    # ------------------------------------------------------------------ batched queries for observers
    def predict_policy(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P(s) clipped to the bounds, and σ_p(s), at states ``(M, d)``: two ``(M, k)`` arrays."""
        S = np.atleast_2d(np.asarray(states, dtype=np.float64))
        means, stds = zip(*(p.predict(S) for p in self.policies), strict=True)
        mean = np.clip(np.stack(means, axis=1), self.action_low, self.action_high)
        return mean, np.stack(stds, axis=1)

    def predict_human_std(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """σ_h at z = (s, a_j) for states ``(M, d)`` and actions ``(M, k)``: ``(M, k)``."""
        S = np.atleast_2d(np.asarray(states, dtype=np.float64))
        A = np.asarray(actions, dtype=np.float64).reshape(S.shape[0], self.action_dim)
        return np.stack(
            [self.human_models[j].predict(np.column_stack([S, A[:, j]]))[1] for j in range(self.action_dim)],
            axis=1,
        )

    def human_input(self, states: np.ndarray, action_values: np.ndarray) -> np.ndarray:
        """The human model's inputs z = (s, a) for states ``(M, d)`` and scalar actions ``(M,)``."""
        return np.column_stack([np.atleast_2d(states), np.asarray(action_values).reshape(-1)])

    # ------------------------------------------------------------------ mirroring
    def unshare(self) -> None:
        """Hold every GP's factor in arrays of this process's own (see ``OnlineGP.unshare``): after a fork."""
        for gp in (*self.policies, *self.human_models):
            gp.unshare()

    def share(self, snapshot_bytes: int = 0) -> bool:
        """Put every GP's factor in memory that a process forked from this one sees (``OnlineGP.share``).

        Before a fork, for a copy that ``follow``s this learner instead of holding factors of its own. When the
        factors take at most ``snapshot_bytes`` together, they are also kept as they are for the copy, which builds
        its first maps from them at once (``release`` after the fork). False, and nothing shared, when a GP has no
        budget to make room for.
        """
        gps = (*self.policies, *self.human_models)
        if any(gp.max_size is None for gp in gps):
            return False
        snapshot = sum(8 * len(gp) ** 2 for gp in gps) <= snapshot_bytes
        return all([gp.share(snapshot) for gp in gps])

    def release(self) -> None:
        """After the fork: leave the snapshot ``share`` kept to the copy (see ``OnlineGP.release``)."""
        for gp in (*self.policies, *self.human_models):
            gp.release()

    def follow(self) -> None:
        """In the forked copy of a ``share``d learner: take its changes from ``apply_feed`` and read its factors."""
        for gp in (*self.policies, *self.human_models):
            gp.follow()

    def open_feed(self) -> None:
        """Record every change of this learner from now on, for ``apply_feed`` on a copy of it as it is now.

        A process that draws the maps keeps such a copy without re-running the corrections: each one arrives as
        the O(N) by-products the learner computed (see ``gpc.gp.ChangeFeed``), so the copy never solves.
        """
        self._feeds = [gp.feed() for gp in (*self.policies, *self.human_models)]

    def read_feed(self) -> tuple | None:
        """What changed since ``open_feed`` or the last call (picklable; its arrays are copies), or None."""
        changes = tuple(feed.drain() for feed in self._feeds)
        if not any(changes):
            return None
        scaling = None
        if self.config.scaling == "normalized":
            scaling = (self._policy_scaling.state(), [sc.state() for sc in self._human_scalings],
                       self._policy_weights_used.copy(), [w.copy() for w in self._human_weights_used])
        return changes, self.corrections, self.last_update, scaling

    def close_feed(self) -> None:
        """Stop recording changes."""
        for feed in getattr(self, "_feeds", ()):
            feed.close()
        self._feeds = []

    def apply_feed(self, feed: tuple) -> None:
        """Make the changes ``read_feed`` of an identical learner returned; the result equals it bit for bit."""
        changes, corrections, last_update, scaling = feed
        for gp, recorded in zip((*self.policies, *self.human_models), changes, strict=True):
            if recorded:
                gp.apply(recorded)
        self.corrections, self.last_update = int(corrections), last_update
        if scaling is not None:
            policy_state, human_states, policy_used, human_used = scaling
            self._policy_scaling = NormalizedScaling.from_state(policy_state)
            self._human_scalings = [NormalizedScaling.from_state(st) for st in human_states]
            self._policy_weights_used, self._human_weights_used = policy_used, list(human_used)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> Path:
        """Write config, both GPs of every dimension (data and factor) and the scaling state to ``.npz``."""
        arrays: dict[str, np.ndarray] = {"policy_weights_used": self._policy_weights_used}
        for name, value in self._policy_scaling.state().items():
            arrays[f"policy_scaling_{name}"] = np.asarray(value)
        for j in range(self.action_dim):
            for prefix, gp in ((f"policy{j}", self.policies[j]), (f"human{j}", self.human_models[j])):
                n = len(gp)
                arrays[f"{prefix}_X"] = gp.inputs.reshape(n, -1) if n else np.empty((0, 0))
                arrays[f"{prefix}_y"] = np.array(gp.targets)
                arrays[f"{prefix}_L"] = gp.factor[np.tril_indices(n)]
                arrays[f"{prefix}_beta"] = gp.whitened_targets
            for name, value in self._human_scalings[j].state().items():
                arrays[f"human{j}_scaling_{name}"] = np.asarray(value)
            arrays[f"human{j}_weights_used"] = self._human_weights_used[j]
        if self.delays is not None:
            for name, value in self.delays.state().items():
                arrays[f"credit_delays_{name}"] = value
        return self._save_with(path, arrays)

    @classmethod
    def load(cls, path: str | Path) -> GPC:
        """Read a learner written by ``save``; predictions are bit-for-bit those of the saved learner."""
        learner, arrays = cls._load_with(path, ("gpc", "gpc-ns"), GPCConfig, "GPC")
        config = learner.config
        try:
            scaling_cls = CustomScaling if config.scaling == "custom" else NormalizedScaling
            learner._policy_scaling = scaling_cls.from_state(_prefixed(arrays, "policy_scaling_"))
            learner._policy_weights_used = arrays["policy_weights_used"]
            policies, humans = [], []
            for j in range(learner.action_dim):
                learner._human_scalings[j] = scaling_cls.from_state(_prefixed(arrays, f"human{j}_scaling_"))
                learner._human_weights_used[j] = arrays[f"human{j}_weights_used"]
                d = learner.observation_dim
                policies.append(_gp_from(arrays, f"policy{j}", learner._policy_kernel(), config.policy_noise, d,
                                         config.max_policy_points))
                humans.append(_gp_from(arrays, f"human{j}", learner._human_kernel(j), config.human_noise, d + 1,
                                       config.max_human_points))
            delays = _prefixed(arrays, "credit_delays_")
            if learner.delays is not None and delays:  # a file from before the estimate starts it afresh
                learner.delays = DelayEstimator.from_state(delays)
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"{path}: the GPC policy is incomplete or inconsistent ({exc})") from exc
        for gp in policies:
            gp.max_size = max(config.max_policy_points, len(gp))
        for gp in humans:
            gp.max_size = max(config.max_human_points, len(gp))
        learner.policies, learner.human_models = tuple(policies), tuple(humans)
        return learner

    # ------------------------------------------------------------------ internals
    def _credited(self, s: np.ndarray, a: np.ndarray, delay: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The state and action a correction of (s, a) is credited to (those of ``delay`` steps earlier).

        The trace holds the states ``act`` was called with, newest last; a correction of a state that was not
        the latest acted one is taken as a new step. At the start of an episode, when the trace is shorter than
        the delay, the oldest step stands in. The teacher judged the action taken then, but the policy at that
        state may have moved since (corrections of nearby states during the delay):

        - "then" corrects the action taken then: a + r·h can pull the policy back from where it has moved;
        - "now" corrects the policy's current action there (P(s) clipped, as ``act`` gives it): it can
          overshoot when the policy has already moved the way h asks;
        - "capped" corrects the current action but never past what the teacher asked then (a_then + r·h), and
          never backwards;
        - "soft" corrects the current action by a step that shrinks with how far the policy has already moved
          there the way h asks: most of the teacher's corrections of such a moved action would still point the
          same way, but by less. The third value returned is a_then, for "capped" and "soft" (else None).
        """
        if not self._trace or not np.array_equal(self._trace[-1][0], s):
            self._trace.append((s.copy(), a.copy()))
        steps = self._trace
        judged_s, judged_a = steps[max(0, len(steps) - 1 - delay)]
        if self.config.credit_action == "then":
            return judged_s, judged_a, None
        now = np.array([min(max(self.policies[j].predict_one(judged_s)[0], low), high)
                        for j, (low, high) in enumerate(self._bounds)])
        return judged_s, now, (judged_a if self.config.credit_action in ("capped", "soft") else None)

    def _policy_kernel(self) -> Matern:
        cfg = self.config
        return Matern(cfg.policy_variance, cfg.policy_lengthscale * self._policy_weights_used, nu=cfg.policy_nu)

    def _human_kernel(self, j: int) -> SquaredExponential:
        cfg = self.config
        return SquaredExponential(cfg.human_variance, cfg.human_lengthscale * self._human_weights_used[j])

    def _update_scaling(self, s: np.ndarray, a: np.ndarray, corrected: np.ndarray) -> None:
        """GPC-NS (Alg. 2, line 12): update the running variances, and the kernels when they have drifted.

        A new length-scale changes every entry of K, so no O(N²) update exists: the GP is refactorised
        (O(N³)). Doing that on every correction, as the algorithm is written, would cost what the online GP
        saves; the running variances settle as 1/n, so rebuilding only when a weight has moved by more than
        ``rebuild_tolerance`` makes the rebuilds rare (about logarithmic in the number of corrections) while
        the kernels stay within that tolerance of Alg. 2.
        """
        if self.config.scaling != "normalized":
            return
        tol = self.config.rebuild_tolerance
        self._policy_scaling.observe(s)
        if _drifted(self._policy_scaling.weights(), self._policy_weights_used, tol):
            self._policy_weights_used = self._policy_scaling.weights()
            for policy in self.policies:
                policy.set_kernel(self._policy_kernel())
        for j in corrected:
            scaling = self._human_scalings[j]
            scaling.observe(self._z(s, a[j]))
            if _drifted(scaling.weights(), self._human_weights_used[j], tol):
                self._human_weights_used[j] = scaling.weights()
                self.human_models[j].set_kernel(self._human_kernel(j))

    @staticmethod
    def _z(s: np.ndarray, a_j: float) -> np.ndarray:
        z = np.empty(s.size + 1)
        z[:-1] = s
        z[-1] = a_j
        return z

    @staticmethod
    def _weights(weights: tuple[float, ...] | None, size: int, name: str) -> np.ndarray:
        if weights is None:
            return np.ones(size)
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (size,):
            raise ValueError(f"GPCConfig.{name} needs {size} values, got {len(weights)}: {weights}")
        return w


def _drifted(weights: np.ndarray, used: np.ndarray, tolerance: float) -> bool:
    return bool(np.any(np.abs(weights / used - 1.0) > tolerance))


def _prefixed(arrays: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {key[len(prefix):]: value for key, value in arrays.items() if key.startswith(prefix)}


def _gp_from(arrays: dict[str, np.ndarray], prefix: str, kernel: Any, noise: float, dim: int,
             max_size: int | None = None) -> OnlineGP:
    """One GP of a policy file, checked: inputs of width ``dim``, finite data, and a usable factor.

    Its capacity stops at ``max_size`` (the learner's budget), so a loaded 3000-point policy does not hold a
    6000² factor.

    A factor that is not finite or not positive on its diagonal (a damaged file) is rebuilt from the data,
    which fully determine it; data that are not finite make the file unusable (``ValueError``).
    """
    X = np.asarray(arrays[f"{prefix}_X"], dtype=np.float64)
    y = np.asarray(arrays[f"{prefix}_y"], dtype=np.float64).reshape(-1)
    packed = np.asarray(arrays[f"{prefix}_L"], dtype=np.float64)
    n = y.size
    if n == 0:
        return OnlineGP(kernel, noise, max_size=max_size)
    if X.shape != (n, dim):
        raise ValueError(f"{prefix}: inputs of shape {X.shape}, expected ({n}, {dim})")
    if not (np.isfinite(X).all() and np.isfinite(y).all()):
        raise ValueError(f"{prefix}: its inputs or targets are not all finite")
    if packed.size != n * (n + 1) // 2:
        raise ValueError(f"{prefix}: a factor of {packed.size} entries does not fit {n} points")
    factor = np.zeros((n, n))
    factor[np.tril_indices(n)] = packed
    beta = arrays.get(f"{prefix}_beta")
    if not (np.isfinite(packed).all() and np.all(np.diag(factor) > 0)) or (
            beta is not None and not np.isfinite(beta).all()):
        return OnlineGP.from_data(kernel, noise, X, y, max_size=max_size)  # refactorised from the data
    return OnlineGP.from_data(kernel, noise, X, y, factor=factor, whitened=beta, max_size=max_size)
