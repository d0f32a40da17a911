"""Every learner's settings per task, in one table: the paper's Table II and the tuned presets, GPC and COACH.

``preset(env, learner, variant)`` is the one way to read them; ``variant`` is "tuned" (the defaults) or
"paper". The README's results say how each tuned value was found and what it measured.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gpc._files import atomic_write
from gpc.agent import GPCConfig
from gpc.coach import CoachConfig

__all__ = ["COACH_PRESETS", "GPC_PRESETS", "PAPER_PRESETS", "VARIANTS", "PresetFile", "PresetFileError",
           "load_preset_file", "preset", "write_preset_file"]

VARIANTS = ("tuned", "paper")


def table_ii(
    env: str,
    learner: str,
    *,
    human_variance: float,
    human_lengthscale: float,
    policy_variance: float,
    policy_lengthscale: float,
    policy_nu: float,
    constant_rate: float,
) -> GPCConfig:
    """One row of the paper's Table II (c_h, l_h, c_p, l_p, ν_p, c_r) as a ``GPCConfig`` with unit weights.

    The table leaves the noise levels open; here they follow its variances: σ_n = 0.01·√c_p for the policy,
    so that it passes through its dictionary, and 0.1·√c_h for the human model.
    """
    return GPCConfig(
        human_variance=human_variance,
        human_lengthscale=human_lengthscale,
        policy_variance=policy_variance,
        policy_lengthscale=policy_lengthscale,
        policy_nu=policy_nu,
        constant_rate=constant_rate,
        policy_noise=0.01 * math.sqrt(policy_variance),
        human_noise=0.1 * math.sqrt(human_variance),
        scaling="normalized" if learner == "gpc-ns" else "custom",
    )


PAPER_PRESETS: dict[tuple[str, str], GPCConfig] = {
    ("pendulum", "gpc"): table_ii("pendulum", "gpc", human_variance=0.7, human_lengthscale=0.1, policy_variance=0.01,
                                  policy_lengthscale=0.7, policy_nu=0.5, constant_rate=0.01),
    ("pendulum", "gpc-ns"): table_ii("pendulum", "gpc-ns", human_variance=0.45, human_lengthscale=0.1,
                                     policy_variance=0.03, policy_lengthscale=0.5, policy_nu=1.5, constant_rate=0.02),
    ("cartpole", "gpc"): table_ii("cartpole", "gpc", human_variance=0.01, human_lengthscale=0.2, policy_variance=0.01,
                                  policy_lengthscale=0.2, policy_nu=1.5, constant_rate=0.02),
    ("cartpole", "gpc-ns"): table_ii("cartpole", "gpc-ns", human_variance=0.08, human_lengthscale=0.5,
                                     policy_variance=1e-3, policy_lengthscale=0.7, policy_nu=1.5, constant_rate=0.05),
    ("lunarlander", "gpc"): table_ii("lunarlander", "gpc", human_variance=0.01, human_lengthscale=0.2,
                                     policy_variance=0.01, policy_lengthscale=0.4, policy_nu=1.5, constant_rate=0.02),
    ("lunarlander", "gpc-ns"): table_ii("lunarlander", "gpc-ns", human_variance=0.08, human_lengthscale=0.2,
                                        policy_variance=1e-3, policy_lengthscale=0.6, policy_nu=1.5,
                                        constant_rate=0.05),
}
"""The paper's Table II, GPC-CS ("gpc") and GPC-NS ("gpc-ns"), per task."""

# Typical magnitudes of each observation during a good episode: the GPC-CS weights. Dividing by these,
# rather than by the observation space's range, keeps the kernel about as wide as the region the states
# really visit; a kernel far wider makes σ_p small everywhere, so sparsification replaces nearly every
# correction and the dictionary (and learning) stalls.
_LUNAR_WEIGHTS = (0.5, 1.0, 0.5, 0.5, 0.3, 0.3, 1.0, 1.0)
# Cart-Pole: widths roughly matching how much each state must change to move the reference's action by one
# unit; Table II's l_p = 0.2 on raw states is far narrower along x and ẋ than that.
_CARTPOLE_WEIGHTS = (4.0, 4.0, 0.1, 0.5)
_PENDULUM_WEIGHTS = (4.416328142447872, 2.6705629313354033, 15.30928510294426)

# The tuned GPC-CS presets change Table II's rows as follows (the noise levels stay those of Table II's
# variances, as ``table_ii`` sets them, also where a variance is changed, except for Cart-Pole's policy below;
# Pendulum's, found by a search, scale with its variances instead, as ``gpc tune`` tied them then):
# - Pendulum: found by ``gpc tune pendulum --condition 0.2,0,20,-150 --condition 0.05,0.2,30,-300 --seeds 10``
#   (both learning targets at once, training seeds 0–9; checked on seeds 100–109, see the README). The
#   reference is bang-bang (±2 while swinging up), and c_r 0.93 makes one correction nearly a full-torque
#   step; the policy is rough (ν 0.5) and wide (length-scales l_p·w 3.0, 1.8 and 10.6 on cos θ, sin θ, θ̇)
#   with a small c_p, the human model's σ_h is large (c_h 9.2), and the low threshold 0.093 replaces only
#   where the policy is already sure.
# - Cart-Pole: the widths above, ν 0.5, l_p 0.8, c_h 0.2 and c_r 0.05 (a larger rate), threshold 0.25, and
#   the policy's noise at its prior σ (σ_n = √c_p, not Table II's 0.01·√c_p): the policy then averages
#   neighbouring corrections instead of passing through each, so a wrong one is outvoted by the right ones
#   near it. With e = 0.2, 70 % of 200 seeds (500–699) reach 200 instead of 58 %, 94 % after 30 episodes
#   instead of 82 %, and with a 0.4 s delay 93 of 100 seeds reach 190 instead of 86 (benchmarks/
#   wrong_feedback.py; the ratio was chosen on seeds 300–399).
# - Lunar Lander: the rate was barely above the oracle's 5 % dead-zone; c_r 0.1 and c_h 0.05 raise it, and
#   l_p 0.8 lets each correction cover more of the state space. With credit assignment (a person, whose
#   corrections come late; off in the paper's studies) a correction goes 3 steps further back than the delay:
#   a correction placed a little upstream of where the lander was makes the policy act a little earlier there.
#   Dev seeds 1000-1009, 0.3 s delay, the soft step: 248.8 ± 22.1 at 18 steps against 214.7 ± 54.2 at 15; 0.4 ±
#   0.15 s on seeds 1000-1019: 188.1 ± 47.5 at 23 against 150.1 ± 52.7 at 20 (and 105.1 at 17, 180.3 at 26).
#   Pendulum and Cart-Pole gain nothing from it and have none.
# GPC-NS needs no per-task weights. Its tuned presets were searched as GPC-CS's Pendulum one was, from Table II's
# row, on training seeds 0–9 (evaluation seeds 2 000 000 + s), apart from gpc reproduce's (docs/tuning.md):
# - Pendulum: ``gpc tune pendulum --learner gpc-ns --from paper --condition 0.2,0,20,-150
#   --condition 0.05,0.2,30,-300 --seeds 10 --trials 50`` (Table II's row scores -131.8, the best trial -2.2: both
#   targets nearly met). Its human model is so narrow (l_h 0.009) that σ_h stays near its prior √c_h ≈ 1.9 at
#   nearly every correction (docs/tuning.md): what adapts in its rate is σ_p alone.
# - Cart-Pole: ``gpc tune cartpole --learner gpc-ns --from paper --feedback-rate 0.05 --error-rate 0.2 --episodes 10
#   --seeds 10 --trials 50`` (the learning benchmark's Cart-Pole cell; Table II's row scores 103.8, the best
#   trial 127.3): wider and rougher than Table II's, with a larger rate (c_h 0.65, c_r 0.08).
# Both beat Table II's rows on the learning benchmark's seeds 100–109 too (docs/tuning.md).
# - Lunar Lander: none (Table II's row): a search there costs hours for a handful of trials on this machine.
GPC_PRESETS: dict[tuple[str, str], GPCConfig] = {
    ("pendulum", "gpc"): PAPER_PRESETS[("pendulum", "gpc")].replace(
        # The search's values in full: rounded to three digits, one of seeds 100–109 of the γ 0.05, e 0.2 cell
        # falls from −264 to −774 (the cell's mean to −318), so the cell is met, but not with room to spare.
        policy_weights=_PENDULUM_WEIGHTS, human_weights=(*_PENDULUM_WEIGHTS, 1.0),
        policy_lengthscale=0.6895777847253971, policy_nu=0.5, policy_variance=0.0011735667833698408,
        policy_noise=0.0003425736101000544, human_variance=9.227496922887095, human_noise=0.2075130171984554,
        human_lengthscale=0.2659155727670138, constant_rate=0.9251943895662738, threshold=0.0932834388935615),
    ("pendulum", "gpc-ns"): PAPER_PRESETS[("pendulum", "gpc-ns")].replace(
        policy_lengthscale=0.9723365824362594, policy_nu=0.5, policy_variance=2.1654417897818607,
        policy_noise=0.0015166613368832495, human_variance=3.79131977182772, human_noise=0.19471311645155598,
        human_lengthscale=0.009354673115025065, constant_rate=0.0016293161254211151, threshold=0.13077755830893711),
    ("cartpole", "gpc"): PAPER_PRESETS[("cartpole", "gpc")].replace(
        policy_weights=_CARTPOLE_WEIGHTS, human_weights=(*_CARTPOLE_WEIGHTS, 1.0), policy_lengthscale=0.8,
        policy_nu=0.5, policy_noise=0.1, human_variance=0.2, constant_rate=0.05, threshold=0.25),
    ("cartpole", "gpc-ns"): PAPER_PRESETS[("cartpole", "gpc-ns")].replace(
        policy_lengthscale=1.0158714673090847, policy_nu=1.5, policy_variance=0.001458471188561532,
        policy_noise=0.0071723873524343305, human_variance=0.6513743021521227, human_noise=0.08070776308089096,
        human_lengthscale=0.07888033745099955, constant_rate=0.08015264356042968, threshold=0.18884765304368045),
    ("lunarlander", "gpc"): PAPER_PRESETS[("lunarlander", "gpc")].replace(
        policy_weights=_LUNAR_WEIGHTS, human_weights=(*_LUNAR_WEIGHTS, 1.0), constant_rate=0.1, human_variance=0.05,
        policy_lengthscale=0.8, credit_lead=3),
    ("lunarlander", "gpc-ns"): PAPER_PRESETS[("lunarlander", "gpc-ns")],
}
"""The tuned GPC presets (the defaults), per task and scaling."""

# COACH: the grid a careful user would lay out for each task, over the region the reference controller's
# episodes visit. The rates are shared: narrow RBFs (σ = ½ spacing), β = 0.5, c_c = 0.2; e is the action range
# (¾ of it on the pendulum). They come from a small hand-run oracle sweep when COACH was added (γ = 0.05 and 0.2,
# no erroneous feedback, training seeds 0–2, each final policy evaluated on 10 episodes from seeds 1000 + s);
# COACH-gym's σ = 1 spacing, e = 1 and c_c = 0.05 spread each correction so thinly that the pendulum barely
# learns. The paper gives no values for COACH, so "paper" and "tuned" are the same grids.
COACH_PRESETS: dict[str, CoachConfig] = {
    # 15 × 15 over angle θ ∈ [-π, π] × angular velocity θ̇ ∈ [-8, 8] (the whole reachable state space).
    "pendulum": CoachConfig(
        centers_per_dim=(15, 15), low=(-math.pi, -8.0), high=(math.pi, 8.0), width=0.5,
        error_magnitude=3.0, human_rate=0.5, constant_rate=0.2, to_features="pendulum_angle",
    ),
    # COACH-gym's 4⁴ grid over (x, ẋ, θ, θ̇), with extents covering the states the task allows (cart ±2.4 m,
    # pole ±0.7 rad = the 40° limit) rather than COACH-gym's narrow ones.
    "cartpole": CoachConfig(
        centers_per_dim=(4, 4, 4, 4), low=(-2.4, -2.0, -0.7, -2.0), high=(2.4, 2.0, 0.7, 2.0), width=0.5,
        error_magnitude=2.0, human_rate=0.5, constant_rate=0.2,
    ),
    # (x, y, ẋ, ẏ, angle, angular velocity, left leg, right leg): 3 centres on each continuous coordinate over
    # the region a landing visits (a little wider than the heuristic pilot's), 2 on each leg contact (0 or 1).
    # Finer grids learn more slowly from the same feedback: with 4 centres per coordinate ‖φ‖² is 6× smaller,
    # and so is what one correction changes where it is given.
    "lunarlander": CoachConfig(
        centers_per_dim=(3, 3, 3, 3, 3, 3, 2, 2),
        low=(-1.0, 0.0, -1.0, -1.5, -0.6, -1.0, 0.0, 0.0),
        high=(1.0, 1.5, 1.0, 0.5, 0.6, 1.0, 1.0, 1.0),
        width=0.5, error_magnitude=2.0, human_rate=0.5, constant_rate=0.2,
    ),
}
"""COACH's grids and rates per task (the same for both variants)."""


def preset(env: str, learner: str, variant: str = "tuned") -> Any | None:
    """The preset config of ``learner`` on ``env`` (None where there is none), tuned or as in the paper."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown preset variant {variant!r}: use {' or '.join(VARIANTS)}")
    if learner == "coach":
        return COACH_PRESETS.get(env)
    table = GPC_PRESETS if variant == "tuned" else PAPER_PRESETS
    return table.get((env, learner))


# ------------------------------------------------------------------------------------------ preset files
class PresetFileError(ValueError):
    """A preset file that cannot be read or holds a setting its learner does not take (one line)."""


_LEARNER_CONFIGS: dict[str, type] = {"gpc": GPCConfig, "gpc-ns": GPCConfig, "coach": CoachConfig}


@dataclass(frozen=True)
class PresetFile:
    """Settings per (environment, learner) on top of a base variant, as ``gpc tune`` writes them.

    Attributes:
        base: the variant the settings change ("tuned" or "paper").
        settings: per (env, learner), the settings that differ from the base (validated, JSON-able).
        path: where it was read from (None if made in memory).
    """

    base: str = "tuned"
    settings: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)
    path: Path | None = None

    def overrides(self, env: str, learner: str) -> dict[str, Any]:
        """The settings for ``learner`` on ``env`` (empty where the file has none: the base applies)."""
        return dict(self.settings.get((env, learner), {}))

    def config(self, env: str, learner: str) -> Any | None:
        """The whole config: the base variant's preset with this file's settings (None if neither has any)."""
        base = preset(env, learner, self.base)
        changes = self.overrides(env, learner)
        if base is None:
            return _LEARNER_CONFIGS[learner](**changes) if changes and learner != "coach" else None
        return base.replace(**changes) if changes else base


def _check_settings(where: str, learner: str, table: Any) -> dict[str, Any]:
    if learner not in _LEARNER_CONFIGS:
        raise PresetFileError(f"{where}: unknown learner {learner!r} (use {', '.join(_LEARNER_CONFIGS)})")
    if not isinstance(table, dict):
        raise PresetFileError(f"{where}.{learner} must be a table of settings")
    fields = {f.name: f for f in dataclasses.fields(_LEARNER_CONFIGS[learner])}
    out = {}
    for key, value in table.items():
        if key not in fields:
            raise PresetFileError(f"{where}.{learner}: unknown setting {key!r}; known: {', '.join(fields)}")
        constraint = fields[key].metadata.get("constraint")
        try:
            value = constraint.convert(f"{where}.{learner}.{key}", value) if constraint else value
        except ValueError as exc:
            raise PresetFileError(str(exc)) from None
        out[key] = list(value) if isinstance(value, tuple) else value
    return out


def load_preset_file(path: str | Path) -> PresetFile:
    """Read a preset file (TOML) written by ``gpc tune`` or by hand; every value is checked against its setting.

    The format: an optional top-level ``base = "tuned"`` or ``"paper"`` (default "tuned": the variant the
    settings change), then one table per environment and learner holding the settings that differ, e.g.::

        base = "paper"

        [pendulum.gpc]
        human_variance = 1.5
        policy_weights = [1.0, 1.0, 2.0]

    A learner is built from it as ``make_learner(learner, env, variant=f.base, **f.overrides(env_name,
    learner))`` (``gpc.registry``), which is what ``gpc teach --preset FILE``, ``gpc reproduce --preset FILE``
    and ``gpc tune --from FILE`` do. Environments or learners the file does not name keep the base variant.

    Raises:
        PresetFileError: the file is missing, not TOML, names an unknown learner or setting, or holds a value
            its setting refuses (one line, naming the table and key).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        hint = f" (the built-in presets are {' and '.join(VARIANTS)})" if not path.exists() else ""
        raise PresetFileError(f"cannot read preset file {path}: {exc.strerror or exc}{hint}") from None
    except UnicodeDecodeError as exc:  # no strerror: it is a ValueError
        raise PresetFileError(f"preset file {path} is not UTF-8 text (byte {exc.start}): save it as UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise PresetFileError(f"preset file {path} is not valid TOML: {exc}") from None
    base = data.pop("base", "tuned")
    if base not in VARIANTS:
        raise PresetFileError(f"{path}: base must be one of {', '.join(VARIANTS)}, got {base!r}")
    settings: dict[tuple[str, str], dict[str, Any]] = {}
    for env, learners in data.items():
        if not isinstance(learners, dict):
            raise PresetFileError(f"{path}: {env!r} must be a table [{env}.LEARNER] of settings")
        for learner, table in learners.items():
            settings[(env, learner)] = _check_settings(f"{path.name}: {env}", learner, table)
    return PresetFile(base, settings, path)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        if isinstance(value, float) and not math.isfinite(value):
            raise PresetFileError(f"a preset value must be finite, got {value!r}")
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise PresetFileError(f"cannot write {value!r} to a preset file")


def _toml_key(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else _toml_value(name)


def write_preset_file(path: str | Path, presets: PresetFile, comments: list[str] = ()) -> Path:
    """Write ``presets`` as TOML that ``load_preset_file`` reads back to the same values; atomically.

    Args:
        path: where to write.
        presets: the base and the settings per (env, learner).
        comments: lines written as ``#`` comments at the top (e.g. how the settings were found).
    """
    path = Path(path)
    lines = [f"# {c}" for c in comments]
    lines += [f"base = {_toml_value(presets.base)}", ""]
    for (env, learner), table in sorted(presets.settings.items()):
        lines.append(f"[{_toml_key(env)}.{_toml_key(learner)}]")
        lines += [f"{name} = {_toml_value(value)}" for name, value in sorted(table.items())]
        lines.append("")
    return atomic_write(path, "\n".join(lines))  # whole or not at all, with the umask's permissions
