"""What every learner (GPC, GPC-NS, COACH) shares: its results, its contract and its policy files."""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "FORMAT_VERSION",
    "Action",
    "Learner",
    "PolicyFileError",
    "Update",
    "load_learner",
    "read_policy_file",
    "write_policy_file",
]

FORMAT_VERSION = 1


@dataclass(frozen=True)
class Action:
    """What a learner does in a state. Every field has one entry per action dimension ``(k,)``.

    Attributes:
        action: the action sent to the environment, clipped to its bounds.
        policy_std: σ_p(s), the policy's uncertainty (NaN where a learner has no such notion).
        human_std: σ_h(s, a), the human model's uncertainty at the action taken (NaN where not applicable).
        query_probability: the active-learning probability c_a·σ_h + γ_c of asking for feedback.
    """

    action: np.ndarray
    policy_std: np.ndarray
    human_std: np.ndarray
    query_probability: np.ndarray


@dataclass(frozen=True)
class Update:
    """What a correction did, per action dimension ``(k,)``; dimensions without feedback hold NaN / False / -1.

    Attributes:
        rate: the learning rate r used (Alg. 2, line 8).
        replaced: True where the new dictionary entry replaced the nearest one (Alg. 3), False where appended.
        index: the entry's index in the policy dictionary after the update.
        target: the corrected action a + r·h that entered the dictionary.
    """

    rate: np.ndarray
    replaced: np.ndarray
    index: np.ndarray
    target: np.ndarray


@runtime_checkable
class Learner(Protocol):
    """The contract between the teaching loop and any learner."""

    name: str
    action_low: np.ndarray
    action_high: np.ndarray

    def act(self, state: np.ndarray) -> Action:
        """The action in ``state`` and the uncertainties that go with it."""
        ...

    def correct(self, state: np.ndarray, action: np.ndarray, h: np.ndarray) -> Update:
        """Learn from feedback h ∈ {-1, 0, +1}ᵏ on ``action`` taken in ``state``."""
        ...

    def save(self, path: str | Path) -> None:
        """Write the learner to a ``.npz`` policy file."""
        ...

    def dictionary_size(self) -> int:
        """The number of points in the policy's dictionary (summed over action dimensions)."""
        ...


class PolicyFileError(ValueError):
    """A policy file that cannot be read: missing, truncated, corrupted, foreign or of another version."""


def write_policy_file(path: str | Path, learner: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` and JSON ``meta`` to ``path`` (``.npz``, no pickles); returns the path written."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"format": "gpc-policy", "format_version": FORMAT_VERSION, "learner": learner, **meta}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, header=np.array(json.dumps(header)), **arrays)
    tmp.replace(path)  # never leave a half-written policy behind, even if interrupted
    return path


def read_policy_file(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a policy file: its header and arrays, or a ``PolicyFileError`` that names the file and the fault."""
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such policy file (expected a .npz written by `gpc teach --policy-out`)")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise PolicyFileError(f"{path}: not a readable .npz file ({exc}); it may be truncated or corrupted") from exc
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


def load_learner(path: str | Path) -> Learner:
    """Load a learner of any kind from its policy file."""
    header, _ = read_policy_file(path)
    kind = header.get("learner")
    if kind in ("gpc", "gpc-ns"):
        from gpc.agent import GPC

        return GPC.load(path)
    if kind == "coach":
        from gpc.coach import Coach

        return Coach.load(path)
    raise PolicyFileError(f"{path}: unknown learner {kind!r} (expected gpc, gpc-ns or coach)")
