"""Gaussian Process Coach: learn a policy from corrective feedback (Wout, Scholten, Celemin and Kober).

The core is the learner and the loop; ``viz`` observes and ``teachers`` advise, and ``gpc.app`` (the command
line) wires them together. The contracts are ``gpc.Learner`` and ``gpc.Teacher``; ``gpc.check_learner`` checks
a learner against its contract, and ``gpc.make_learner`` builds any registered learner for an environment.

The names below are loaded on first use (PEP 562), so that ``import gpc.app`` can configure the process
(BLAS threads) before numpy is imported.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gpc.agent import GPC, GPCConfig
    from gpc.check import LearnerContractError, check_learner
    from gpc.coach import Coach, CoachConfig
    from gpc.envs import ENVS, EnvSpec, make_env
    from gpc.gp import OnlineGP
    from gpc.kernels import Matern, SquaredExponential
    from gpc.loop import History, Observer, evaluate, teach
    from gpc.protocols import Action, Feedback, Learner, SessionControl, Teacher, Update
    from gpc.registry import LEARNERS, load_learner, make_learner

_EXPORTS = {
    "ENVS": "gpc.envs",
    "GPC": "gpc.agent",
    "LEARNERS": "gpc.registry",
    "Action": "gpc.protocols",
    "Coach": "gpc.coach",
    "CoachConfig": "gpc.coach",
    "EnvSpec": "gpc.envs",
    "Feedback": "gpc.protocols",
    "GPCConfig": "gpc.agent",
    "History": "gpc.loop",
    "Learner": "gpc.protocols",
    "LearnerContractError": "gpc.check",
    "Matern": "gpc.kernels",
    "Observer": "gpc.loop",
    "OnlineGP": "gpc.gp",
    "SessionControl": "gpc.protocols",
    "SquaredExponential": "gpc.kernels",
    "Teacher": "gpc.protocols",
    "Update": "gpc.protocols",
    "check_learner": "gpc.check",
    "evaluate": "gpc.loop",
    "load_learner": "gpc.registry",
    "make_env": "gpc.envs",
    "make_learner": "gpc.registry",
    "teach": "gpc.loop",
}

__all__ = [
    "Action",
    "Coach",
    "CoachConfig",
    "ENVS",
    "EnvSpec",
    "Feedback",
    "GPC",
    "GPCConfig",
    "History",
    "LEARNERS",
    "Learner",
    "LearnerContractError",
    "Matern",
    "Observer",
    "OnlineGP",
    "SessionControl",
    "SquaredExponential",
    "Teacher",
    "Update",
    "check_learner",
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
