"""What every learner (GPC, GPC-NS, COACH) shares: its bounds, its input checks and its policy files.

The contract itself (``Learner``, ``Action``, ``Update``) is in ``gpc.protocols``; which learners there are, and
how a policy file is loaded back, is in ``gpc.registry``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from gpc._files import atomic_write
from gpc.protocols import Update

__all__ = [
    "FORMAT_VERSION",
    "BoundedLearner",
    "PolicyFileError",
    "read_policy_file",
    "write_policy_file",
]

FORMAT_VERSION = 1


class BoundedLearner:
    """What every learner keeps: its settings, its environment's id, the state dimension and the action bounds.

    A learner builds its models in ``_setup``, which the constructor calls once these are set.

    Args:
        config: the learner's settings (a frozen dataclass).
        observation_dim: the state dimension d.
        action_low: lower action bounds ``(k,)``.
        action_high: upper action bounds ``(k,)``.
        env_id: the environment the learner is for (stored in its policy file, checked when loaded).
    """

    has_gp_maps = False

    @property
    def remembers_acts(self) -> bool:
        """Whether a correction depends on the states ``act`` saw before it (credit assignment)."""
        return False

    def __init__(self, config: Any, observation_dim: int, action_low: np.ndarray, action_high: np.ndarray,
                 env_id: str = "") -> None:
        self.config = config
        self.env_id = env_id
        self.observation_dim = int(observation_dim)
        self.action_low = np.asarray(action_low, dtype=np.float64).reshape(-1)
        self.action_high = np.asarray(action_high, dtype=np.float64).reshape(-1)
        if (self.action_low.shape != self.action_high.shape
                or not np.all(np.isfinite(self.action_low) & np.isfinite(self.action_high))
                or np.any(self.action_low >= self.action_high)):
            raise ValueError(
                f"action bounds must be finite with low < high, got {self.action_low} and {self.action_high}"
            )
        # The bounds as Python floats, for per-step arithmetic that numpy scalars would slow down.
        self._bounds = list(zip(self.action_low.tolist(), self.action_high.tolist(), strict=True))
        self.last_update: Update | None = None
        self.corrections = 0
        self._setup()

    def _setup(self) -> None:
        """Build the learner's models from ``self.config`` (each learner has its own)."""
        raise NotImplementedError

    def new_episode(self) -> None:
        """An episode starts; a learner whose corrections reach back over recent steps forgets them here."""

    @property
    def action_dim(self) -> int:
        """k, the number of action dimensions."""
        return self.action_low.size

    def _state(self, state: np.ndarray) -> np.ndarray:
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.size != self.observation_dim:
            raise ValueError(f"expected a state of dimension {self.observation_dim}, got one of dimension {s.size}")
        if not math.isfinite(s.dot(s)) and not np.isfinite(s).all():
            raise ValueError(f"states must be finite, got {s}")
        return s

    def _save_with(self, path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
        """Write the config, the bounds and the learner's own ``arrays`` to a policy file."""
        meta = {
            "config": dataclasses.asdict(self.config),
            "env_id": self.env_id,
            "observation_dim": self.observation_dim,
            "corrections": self.corrections,
        }
        bounds = {"action_low": self.action_low, "action_high": self.action_high}
        return write_policy_file(path, self.name, meta, {**bounds, **arrays})

    @classmethod
    def _load_with(cls, path: str | Path, kinds: tuple[str, ...], config_type: type, what: str):
        """A learner built from a policy file's config and bounds, and the file's arrays for the rest."""
        header, arrays = read_policy_file(path)
        if header.get("learner") not in kinds:
            raise PolicyFileError(f"{path}: a {header.get('learner')!r} policy, not a {what} one")
        if not isinstance(header.get("config"), dict) or not header["config"]:
            raise PolicyFileError(f"{path}: the {what} policy has no settings (an empty or missing config)")
        try:
            learner = cls(config_type(**header["config"]), int(header["observation_dim"]), arrays["action_low"],
                          arrays["action_high"], env_id=str(header.get("env_id", "")))
            learner.corrections = int(header.get("corrections", 0))
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"{path}: the {what} policy is incomplete or inconsistent ({exc})") from exc
        return learner, arrays

    def _correction(self, state: np.ndarray, action: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, ...]:
        """A correction's state, action and feedback as arrays, checked for shapes and values."""
        s = self._state(state)
        a = np.asarray(getattr(action, "action", action), dtype=np.float64).reshape(-1)
        h = np.asarray(h).reshape(-1)
        if a.size != self.action_dim or h.size != self.action_dim:
            raise ValueError(
                f"expected an action and feedback of {self.action_dim} dimension(s), got {a.size} and {h.size}"
            )
        if not set(h.tolist()) <= {-1, 0, 1}:
            raise ValueError(f"feedback must be -1, 0 or +1 per action dimension, got {h}")
        # Checked in every dimension before any model changes, so a bad value never leaves half an update.
        if not np.isfinite(a).all():
            raise ValueError(f"actions must be finite, got {a}")
        return s, a, h


class PolicyFileError(ValueError):
    """A policy file that cannot be read: missing, truncated, corrupted, foreign or of another version."""


def write_policy_file(path: str | Path, learner: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` and JSON ``meta`` to ``path`` (``.npz``, no pickles); returns the path written."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"format": "gpc-policy", "format_version": FORMAT_VERSION, "learner": learner, **meta}
    # Atomic (gpc._files): a reader, a crash or a second signal sees the old policy or the new one; the file
    # gets the umask's permissions, or keeps an existing file's.
    return atomic_write(path, lambda fh: np.savez(fh, header=np.array(json.dumps(header)), **arrays))


def read_policy_file(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a policy file: its header and arrays, or a ``PolicyFileError`` that names the file and the fault."""
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such policy file (expected a .npz written by `gpc teach --policy-out`)")
    with path.open("rb") as fh:
        head = fh.read(4)
    if head != b"PK\x03\x04":  # every .npz is a zip archive; numpy would take anything else for a pickle
        raise PolicyFileError(f"{path}: not a policy file (a .npz written by `gpc teach --policy-out` starts with "
                              f"PK\\x03\\x04, this one with {head!r})")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        reason = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
        raise PolicyFileError(f"{path}: not a readable .npz file ({reason}); it may be truncated or "
                              "corrupted") from exc
    if "header" not in arrays:
        raise PolicyFileError(f"{path}: a .npz file, but not a gpc policy (it has no header)")
    try:
        header = json.loads(str(arrays.pop("header")))
    except json.JSONDecodeError as exc:
        raise PolicyFileError(f"{path}: the policy header is corrupted ({exc})") from exc
    if not isinstance(header, dict) or header.get("format") != "gpc-policy":
        raise PolicyFileError(f"{path}: a .npz file, but not a gpc policy")
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        raise PolicyFileError(
            f"{path}: policy format version {version}, this gpc reads version {FORMAT_VERSION}; "
            "re-create the policy with this version"
        )
    return header, arrays
