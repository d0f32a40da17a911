"""Gaussian Process Coach: learn a policy from corrective feedback (Wout, Scholten, Celemin and Kober).

The learner and the loop; ``viz`` observes and ``teachers`` advise, and ``gpc.cli`` wires them together.
"""

from gpc.agent import GPC, GPCConfig
from gpc.envs import ENVS, make_env, make_learner
from gpc.gp import OnlineGP
from gpc.kernels import Matern, SquaredExponential
from gpc.learner import Action, Update, load_learner
from gpc.loop import History, Observer, evaluate, teach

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
