"""Cost of one GPC correction against refitting scikit-learn's GP, measured in the same run.

For each dictionary size N and state dimension d: the median time of one ``GPC.correct`` (σ_p and σ_h
predicted, then both GPs updated) when it appends and when it replaces (Alg. 3), against what the paper's
code does after every correction: refit ``GaussianProcessRegressor`` on the policy's and the human model's
data and predict at the new point. Also the 64×64 grid of mean and σ: refreshed incrementally after one
change (``OnlineGP.track``, what the dashboard uses) and predicted from scratch.

The kernels run without the fast-math flags that change rounding (``gpc._linalg.FASTMATH``: the numbers must not
depend on whether a kernel was just compiled or read from numba's cache). ``--fastmath`` also times every
correction with the kernels compiled with ``fastmath=True``, in the same run, and reports the ratio.

    python benchmarks/gp_update.py [--quick] [--json] [--fastmath]
"""

from __future__ import annotations

from gpc._threads import one_blas_thread

one_blas_thread()  # set before numpy is imported

import argparse  # noqa: E402
import contextlib  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: E402
from sklearn.gaussian_process import kernels as sk  # noqa: E402

import gpc._linalg  # noqa: E402
import gpc.gp  # noqa: E402
from gpc.agent import GPC, GPCConfig  # noqa: E402
from gpc.gp import OnlineGP  # noqa: E402


def _fast_kernels() -> object:
    """A second copy of ``gpc._linalg`` compiled with ``fastmath=True`` (not cached, so it never mixes)."""
    source = Path(gpc._linalg.__file__).read_text(encoding="utf-8").replace("cache=True", "cache=False")
    spec = importlib.util.spec_from_loader("gpc_linalg_fastmath", loader=None)
    module = importlib.util.module_from_spec(spec)
    module.__dict__["__file__"] = gpc._linalg.__file__
    exec(compile(source.replace("fastmath=FASTMATH", "fastmath=True"), "gpc_linalg_fastmath", "exec"),
         module.__dict__)
    return module


@contextlib.contextmanager
def kernels(module: object | None):
    """Within the block, the GP calls ``module``'s kernels (None: the installed ones)."""
    names = [n for n in gpc._linalg.__all__ if n in vars(gpc.gp)]
    saved = {n: getattr(gpc.gp, n) for n in names}
    if module is not None:
        for n in names:
            setattr(gpc.gp, n, getattr(module, n))
    try:
        yield
    finally:
        for n, f in saved.items():
            setattr(gpc.gp, n, f)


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


def correction_ms(N: int, d: int, threshold: float, states: np.ndarray, seed: int) -> float:
    """The median time of one correction on a filled learner (the same learner for the same seed)."""
    learner = filled_learner(N, d, threshold, np.random.default_rng(seed))
    it = iter(states)

    def once() -> None:
        s = next(it)
        learner.correct(s, learner.act(s).action, np.array([1]))

    return median_ms(once, len(states))


def interleaved_ms(N: int, d: int, threshold: float, states: np.ndarray, seed: int, fast: object) -> tuple:
    """The median time of one correction with the installed kernels and with ``fast``'s, taken in turns.

    Two identical learners get the same corrections, one correction each in turn, so that a machine whose load
    changes during the run slows both alike: the ratio is what the flags cost.
    """
    exact, quick = (filled_learner(N, d, threshold, np.random.default_rng(seed)) for _ in range(2))
    times: dict[str, list[float]] = {"exact": [], "fast": []}
    for s in states:
        for name, learner, module in (("exact", exact, None), ("fast", quick, fast)):
            with kernels(module):
                started = time.perf_counter()
                learner.correct(s, learner.act(s).action, np.array([1]))
                times[name].append(time.perf_counter() - started)
    return 1e3 * float(np.median(times["exact"])), 1e3 * float(np.median(times["fast"]))


def row(N: int, d: int, repeats: int, rng: np.random.Generator, fast: object | None = None) -> dict:
    states = rng.uniform(-1, 1, size=(repeats, d))
    result: dict[str, float | int] = {"N": N, "d": d}
    seed = int(rng.integers(2**31))
    for kind, threshold in (("append", 0.0), ("replace", 1e9)):
        result[f"ours_{kind}_ms"] = correction_ms(N, d, threshold, states, seed)
        if fast is not None:  # the same corrections with fastmath=True kernels, in turns: a ratio at one load
            exact_ms, fast_ms = interleaved_ms(N, d, threshold, states, seed, fast)
            result[f"fastmath_{kind}_ms"] = fast_ms
            result[f"exact_over_fastmath_{kind}"] = exact_ms / fast_ms
    learner = filled_learner(N, d, 0.0, rng)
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
    parser.add_argument("--fastmath", action="store_true",
                        help="also time the corrections with fastmath=True kernels (the ratio exact / fastmath)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    sizes = (100, 1000) if args.quick else (100, 300, 1000, 3000)
    fast = _fast_kernels() if args.fastmath else None
    # Compile the numba kernels (both sets) before timing anything.
    row(20, 3, 3, np.random.default_rng(1), fast)
    rows = [row(N, d, args.repeats, rng, fast) for N in sizes for d in (3, 9)]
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
    if fast is not None:
        print("\nexact kernels (gpc._linalg.FASTMATH) against fastmath=True, the same corrections in the same run:")
        print("| N | d | append: exact / fastmath | replace: exact / fastmath |")
        print("|---|---|---|---|")
        for r in rows:
            print(f"| {r['N']} | {r['d']} | {r['exact_over_fastmath_append']:.2f} | "
                  f"{r['exact_over_fastmath_replace']:.2f} |")


if __name__ == "__main__":
    main()
