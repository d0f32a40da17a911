"""Gaussian Process Coach: learn a policy from corrective feedback (Wout, Scholten, Celemin and Kober).

The learner and the loop; ``viz`` observes and ``teachers`` advise, and ``gpc.cli`` wires them together.

The names below are loaded on first use (PEP 562), so that ``import gpc.cli`` can configure the process
(BLAS threads) before numpy is imported.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gpc.agent import GPC, GPCConfig
    from gpc.envs import ENVS, make_env, make_learner
    from gpc.gp import OnlineGP
    from gpc.kernels import Matern, SquaredExponential
    from gpc.learner import Action, Update, load_learner
    from gpc.loop import History, Observer, evaluate, teach

_EXPORTS = {
    "ENVS": "gpc.envs",
    "GPC": "gpc.agent",
    "Action": "gpc.learner",
    "GPCConfig": "gpc.agent",
    "History": "gpc.loop",
    "Matern": "gpc.kernels",
    "Observer": "gpc.loop",
    "OnlineGP": "gpc.gp",
    "SquaredExponential": "gpc.kernels",
    "Update": "gpc.learner",
    "evaluate": "gpc.loop",
    "load_learner": "gpc.learner",
    "make_env": "gpc.envs",
    "make_learner": "gpc.envs",
    "teach": "gpc.loop",
}

__all__ = [
    "ENVS",
    "GPC",
    "Action",
    "GPCConfig",
    "History",
    "Matern",
    "Observer",
    "OnlineGP",
    "SquaredExponential",
    "Update",
    "evaluate",
    "load_learner",
    "make_env",
    "make_learner",
    "teach",
]

__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'gpc' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
