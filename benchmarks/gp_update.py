"""Cost of one GPC correction against refitting scikit-learn's GP, measured in the same run.

For each dictionary size N and state dimension d: the median time of one ``GPC.correct`` (σ_p and σ_h
predicted, then both GPs updated) when it appends and when it replaces (Alg. 3), against what the paper's
code does after every correction: refit ``GaussianProcessRegressor`` on the policy's and the human model's
data and predict at the new point. Also the 64×64 grid of mean and σ: refreshed incrementally after one
change (``OnlineGP.track``, what the dashboard uses) and predicted from scratch.

    python benchmarks/gp_update.py [--quick] [--json]
"""

from __future__ import annotations

from gpc._threads import one_blas_thread

one_blas_thread()  # set before numpy is imported

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: E402
from sklearn.gaussian_process import kernels as sk  # noqa: E402

from gpc.agent import GPC, GPCConfig  # noqa: E402
from gpc.gp import OnlineGP  # noqa: E402


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return 1e3 * float(np.median(times))


def filled_learner(N: int, d: int, threshold: float, rng: np.random.Generator) -> GPC:
    config = GPCConfig(policy_variance=0.01, policy_lengthscale=0.7, human_variance=0.7, human_lengthscale=0.5,
                       threshold=threshold, max_policy_points=10 * N, max_human_points=10 * N)
    learner = GPC(config, d, [-1.0], [1.0])
    S = rng.uniform(-1, 1, size=(N, d))
    A = rng.uniform(-1, 1, size=N)
    learner.policies = (OnlineGP.from_data(learner.policies[0].kernel, config.policy_noise, S, A),)
    Z = np.column_stack([S, A])
    H = rng.choice([-1.0, 1.0], size=N)
    learner.human_models = (OnlineGP.from_data(learner.human_models[0].kernel, config.human_noise, Z, H),)
    return learner


def sklearn_refit(learner: GPC, s: np.ndarray, a: float) -> None:
    cfg = learner.config
    policy, human = learner.policies[0], learner.human_models[0]
    matern = sk.Matern(policy.kernel.lengthscale, "fixed", nu=cfg.policy_nu)
    pk = sk.ConstantKernel(cfg.policy_variance, "fixed") * matern
    hk = sk.ConstantKernel(cfg.human_variance, "fixed") * sk.RBF(human.kernel.lengthscale, "fixed")
    p = GaussianProcessRegressor(pk, alpha=cfg.policy_noise**2, optimizer=None).fit(policy.inputs, policy.targets)
    h = GaussianProcessRegressor(hk, alpha=cfg.human_noise**2, optimizer=None).fit(human.inputs, human.targets)
    p.predict(s[None], return_std=True)
    h.predict(np.append(s, a)[None], return_std=True)


def row(N: int, d: int, repeats: int, rng: np.random.Generator) -> dict:
    states = rng.uniform(-1, 1, size=(repeats, d))
    result: dict[str, float | int] = {"N": N, "d": d}
    for kind, threshold in (("append", 0.0), ("replace", 1e9)):
        learner = filled_learner(N, d, threshold, rng)
        it = iter(states)

        def once(learner=learner, it=it) -> None:
            s = next(it)
            learner.correct(s, learner.act(s).action, np.array([1]))

        result[f"ours_{kind}_ms"] = median_ms(once, repeats)
    learner = filled_learner(N, d, 0.0, rng)
    sk_repeats = max(3, min(repeats, int(2000 / N)))
    result["sklearn_refit_ms"] = median_ms(lambda: sklearn_refit(learner, states[0], 0.0), sk_repeats)
    result["speedup_append"] = result["sklearn_refit_ms"] / result["ours_append_ms"]
    result["speedup_replace"] = result["sklearn_refit_ms"] / result["ours_replace_ms"]
    # A 64×64 grid over two state dimensions (others fixed), as the dashboard draws it.
    g = np.linspace(-1, 1, 64)
    grid = np.zeros((64 * 64, d))
    grid[:, 0], grid[:, 1] = np.repeat(g, 64), np.tile(g, 64)
    policy = learner.policies[0]
    tracked = policy.track(grid)
    it = iter(rng.uniform(-1, 1, size=(repeats, d)))
    result["grid_ms"] = median_ms(lambda: (policy.add(next(it), 0.0), tracked.mean, tracked.std), repeats)
    policy.untrack(tracked)
    result["grid_full_ms"] = median_ms(lambda: policy.predict(grid), 3)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only N = 100 and 1000")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=21)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    sizes = (100, 1000) if args.quick else (100, 300, 1000, 3000)
    # Compile the numba kernels before timing anything.
    row(20, 3, 3, np.random.default_rng(1))
    rows = [row(N, d, args.repeats, rng) for N in sizes for d in (3, 9)]
    if args.json:
        print(json.dumps({"rows": [{k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()}
                                   for r in rows]}))
        return
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, BLAS threads "
          f"{os.environ['OPENBLAS_NUM_THREADS']}, median of {args.repeats}")
    print("| N | d | ours append ms | ours replace ms | sklearn refit ms | speedup append | speedup replace "
          "| grid (tracked) ms | grid (from scratch) ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['N']} | {r['d']} | {r['ours_append_ms']:.3f} | {r['ours_replace_ms']:.3f} | "
              f"{r['sklearn_refit_ms']:.1f} | {r['speedup_append']:.0f}× | {r['speedup_replace']:.0f}× | "
              f"{r['grid_ms']:.2f} | {r['grid_full_ms']:.1f} |")


if __name__ == "__main__":
    main()
