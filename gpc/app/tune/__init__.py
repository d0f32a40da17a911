"""``gpc tune ENV``: a hyper-parameter search for a learner under a simulated teacher.

A trial is one set of settings. It teaches ``--seeds K`` seeded sessions with the oracle (training seeds
0 … K−1, each ``--episodes`` long, at ``--feedback-rate`` γ and ``--error-rate`` e) and evaluates each final
policy without feedback on held-out evaluation seeds (``EVAL_SEED + seed``, which no training session and
no benchmark uses); the objective is the mean evaluation return over the K sessions (``--objective mean``), or
the worst of them (``--objective worst``, for a target every seed must meet). After each session the running
objective is reported, and a trial that is doing worse than the others at the same point is stopped early.

The search is model-based: Optuna's TPE sampler, started from the current preset (or ``--from paper``, or a
preset file), with a median pruner on the local backend (in this process, one trial at a time; without
Optuna installed, a seeded random search with the same median rule); on ``--backend ray`` the same TPE
through Ray Tune's ``OptunaSearch`` with ASHA early stopping, several trials at once on a local Ray or a
cluster.

Where the search goes (``search_space``): every field named in ``TUNED`` of the learner's config, over the
range its ``setting`` declares, on a log scale where it declares one (variances, length-scales) and for the
GPC-CS weights (scales, like length-scales). Where the declared range is unbounded, ``RANGES`` chooses one
(and says why), or the search spans two decades either side of the starting value (``DECADE``): the scale
of a variance or length-scale depends on the task's units, which the starting preset fixes, and the best
values found lie up to a decade and more from Table II's. The policy's noise is searched as its ratio to the
prior σ, σ_n/√c_p (``policy_noise_ratio``): Table II's rows set it to 0.01, so that the policy passes through
its dictionary, but with wrong feedback a policy that averages neighbouring corrections learns more often
(Cart-Pole's preset at γ = 0.05, e = 0.2, on 200 seeds: 70 % of them reach 200 at a ratio of 1, 58 % at
0.01). The human model's noise follows its variance (only σ_h enters the algorithm, and its noise made no
measurable difference), and its state weights follow the policy's (as in every preset), so the search spends
no trials on them.

Everything lands in ``--out DIR``: ``tune.json`` (the task), ``trials.jsonl`` (one line per finished trial,
written as it finishes: a second call with the same folder resumes, feeding the finished trials to the
searcher), ``trials.csv`` (every trial), ``best.toml`` (the best settings as a preset file, for ``gpc teach
--preset``, ``gpc reproduce --preset`` and ``gpc tune --from``) and ``tune.rrd`` (the objective per trial,
the best so far, and each setting against the objective).
"""

from gpc.app.tune.command import add_tune, cmd_tune
from gpc.app.tune.outputs import best_trial, read_trials, write_best
from gpc.app.tune.searchers import run_trial, search_local
from gpc.app.tune.space import (
    COACH_SPAN,
    DECADE,
    EVAL_SEED,
    NOISE_RATIO,
    NU_CHOICES,
    RANGES,
    TUNED,
    Dimension,
    Task,
    search_space,
)

__all__ = ["COACH_SPAN", "DECADE", "EVAL_SEED", "NOISE_RATIO", "NU_CHOICES", "RANGES", "TUNED", "Dimension", "Task",
           "add_tune", "best_trial", "cmd_tune", "read_trials", "run_trial", "search_local", "search_space",
           "write_best"]
