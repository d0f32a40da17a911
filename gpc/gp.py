"""An exact Gaussian-process posterior that changes one point at a time.

``OnlineGP`` keeps the Cholesky factor L of K + σ_n²I and the whitened targets β = L⁻¹y. Then, for test
inputs X* with W = L⁻¹K(X, X*) (Rasmussen & Williams, Alg. 2.1):

    mean(X*) = Wᵀβ,    var(X*) = k(X*, X*) − Σ_rows W².

Appending a point adds one row to L (one triangular solve, O(N²)); replacing a point deletes its row and
column with a rank-one update of the trailing block (O(N²), see ``gpc._linalg``) and appends the new one.
Nothing is refactorised from scratch except when the kernel itself changes (``set_kernel``).

A ``TrackedGrid`` keeps W, the mean and the variance for a fixed set of test inputs up to date through every
change in O(N·M), instead of O(N²·M) for a fresh prediction: this is what keeps live maps cheap.

A ``ChangeFeed`` records every change as the O(N) by-products the GP computes anyway (an append's new row of L
and its entry of β; a deletion's index), and ``OnlineGP.apply`` makes the same change to a copy of the GP from
them without any solve, bit for bit: this is how a process that draws the maps mirrors a learner it does not run.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import cholesky, solve_triangular

from gpc._linalg import (
    backward_solve,
    cholesky_delete,
    forward_solve,
    kernel_row,
    link,
    nearest_index,
    point_solve,
    rotate_rows,
    rotate_vector,
    store_row,
)
from gpc.kernels import UNDERFLOW, Kernel

__all__ = ["ChangeFeed", "OnlineGP", "TrackedGrid", "load_compiled"]

# The smallest noise variance, relative to the signal variance: it bounds the condition number of
# K + σ_n²I by about N·1e10, which keeps near-duplicate inputs (frequent in corrective feedback) finite.
NOISE_FLOOR = 1e-10
# Single-point predictions solve with a compiled loop; larger batches copy L once and call LAPACK.
_SMALL_BATCH = 8
# Tracked grids accumulate Σ W² incrementally; recompute it exactly after this many changes.
_GRID_REFRESH_EVERY = 256
# Tracked grids keep W in float32. Its entries below this magnitude are stored as 0 (each adds < 1e-30 to Σ W²,
# far below float32's resolution): then no product of two stored values is subnormal (< 1.2e-38). The squared
# exponential's far tails otherwise fill W with tiny values, and products that underflow into subnormal floats
# run far slower (the README's results give the measurement).
_FLUSH32 = 1e-15
# Appends between two reads of a grid are replayed one by one while the extra passes over W that this costs,
# (b − 1)·N·M entries, cost less than the batched product's numpy calls; beyond it as one matrix product.
_ONE_BY_ONE = 1 << 21
# The largest N × block float64 array that computing a block of a grid's columns from scratch allocates.
_BLOCK_BYTES = 8 << 20


class OnlineGP:
    """Exact GP regression with O(N²) appends and replacements.

    Args:
        kernel: the covariance function (zero prior mean).
        noise: σ_n, the standard deviation of the observation noise (> 0).
        capacity: initial room for points; grows by doubling.
        max_size: the most points the GP will ever hold (None: no bound); the doubling stops there, so a GP
            that fills its budget does not hold a factor up to twice the size it needs.

    Attributes:
        kernel: the covariance function.
        noise: σ_n.
    """

    def __init__(self, kernel: Kernel, noise: float, capacity: int = 64, max_size: int | None = None) -> None:
        if not (np.isfinite(noise) and noise > 0):
            raise ValueError(f"GP noise must be a positive standard deviation, got {noise!r}")
        link()  # the compiled routines, callees first: the same bits in every process
        self.kernel = kernel
        self.noise = float(noise)
        self._noise_var = max(self.noise**2, NOISE_FLOOR * kernel.variance)
        self._n = 0
        self._dim: int | None = None
        self.max_size = None if max_size is None else max(int(max_size), 1)
        self._cap = max(int(capacity), 1) if self.max_size is None else min(max(int(capacity), 1), self.max_size)
        self._X = np.empty((0, 0))
        self._y = np.empty(self._cap)
        # Column-major, so that each column of L (each row of Lᵀ, what ``gpc._linalg`` works on) is contiguous.
        self._L = np.zeros((self._cap, self._cap), order="F")
        self._beta = np.zeros(self._cap)
        self._grids: list[TrackedGrid] = []
        self._version = 0
        # The latest single-point solve: (version, input bytes, (l, l·l, l·β)) with l = L⁻¹k(X, x).
        self._cache: tuple[int, bytes, tuple[np.ndarray, float, float]] | None = None
        self._inv_ls: np.ndarray | None = None  # the kernel's inverse length-scales, one per input dimension
        self._alpha: tuple[int, np.ndarray] | None = None  # (version, α = (K + σ_n²I)⁻¹y)

    # ------------------------------------------------------------------ data access
    def __len__(self) -> int:
        return self._n

    @property
    def inputs(self) -> np.ndarray:
        """The training inputs ``(N, d)`` (a read-only view)."""
        view = self._X[: self._n]
        view.flags.writeable = False
        return view

    @property
    def targets(self) -> np.ndarray:
        """The training targets ``(N,)`` (a read-only view)."""
        view = self._y[: self._n]
        view.flags.writeable = False
        return view

    @property
    def factor(self) -> np.ndarray:
        """The lower Cholesky factor ``(N, N)`` of K + σ_n²I (a copy)."""
        return self._L[: self._n, : self._n].copy()

    @property
    def whitened_targets(self) -> np.ndarray:
        """β = L⁻¹y ``(N,)`` (a copy)."""
        return self._beta[: self._n].copy()

    @property
    def input_dim(self) -> int | None:
        """The input dimension, known once the first point is added."""
        return self._dim

    # ------------------------------------------------------------------ changes
    def add(self, x: np.ndarray, y: float) -> int:
        """Append the observation (x, y); O(N²). Returns its index (the last one)."""
        return self._append(self._check_input(x), float(y))

    def _append(self, x: np.ndarray, y: float) -> int:
        n = self._n
        self._ensure_capacity(n + 1)
        l_vec, ll, lb = self._solve_cached(x)
        # The Schur complement of K + σ_n²I is at least σ_n² in exact arithmetic; clamp rounding below it.
        d = math.sqrt(max(self.kernel.variance + self._noise_var - ll, self._noise_var))
        self._store(x, y, l_vec, d, (y - lb) / d)
        return n

    def _store(self, x: np.ndarray, y: float, l_vec: np.ndarray, d: float, beta: float) -> None:
        """Append a point whose new row of L (l, d) and entry of β are known; capacity must be there."""
        n = self._n
        self._L[n, :n] = l_vec
        self._L[n, n] = d
        self._beta[n] = beta
        self._X[n] = x
        self._y[n] = y
        for grid in self._grids:
            grid._append(x, l_vec, d, n)
        self._n = n + 1
        self._changed()

    def remove(self, index: int) -> None:
        """Delete observation ``index``; O(N²). Later points move down by one."""
        n = self._n
        i = self._check_index(index)
        cached = self._cache if self._cache is not None and self._cache[0] == self._version else None
        cc, ss = cholesky_delete(self._L.T, n, i)
        rotate_vector(self._beta, n, i, cc, ss)
        for grid in self._grids:
            grid._delete(n, i, cc, ss)
        self._beta[n - 1] = 0.0
        self._X[i : n - 1] = self._X[i + 1 : n]
        self._y[i : n - 1] = self._y[i + 1 : n]
        self._n = n - 1
        self._changed()
        if cached is not None:
            # L⁻¹k(X, x) for the point about to replace this one follows the deletion like any W = L⁻¹B
            # (the same rotations), in O(N) instead of a fresh O(N²) solve.
            l_vec = cached[2][0].copy()
            rotate_vector(l_vec, n, i, cc, ss)
            l_vec = l_vec[: n - 1]
            lb = float(l_vec @ self._beta[: n - 1])
            self._cache = (self._version, cached[1], (l_vec, float(l_vec @ l_vec), lb))

    def replace(self, index: int, x: np.ndarray, y: float) -> int:
        """Replace observation ``index`` by (x, y); O(N²).

        The new point goes to the end of the data (the order is the order of the last change), so the
        returned index is N − 1.
        """
        x = self._check_input(x)
        self.remove(index)
        return self._append(x, float(y))

    def set_kernel(self, kernel: Kernel) -> None:
        """Change the kernel and refactorise: O(N³), the one change that cannot be done in O(N²)."""
        self.kernel = kernel
        self._noise_var = max(self.noise**2, NOISE_FLOOR * kernel.variance)
        self._inv_ls = None
        self._refactor()
        for grid in self._grids:
            grid.refresh()

    @classmethod
    def from_data(
        cls,
        kernel: Kernel,
        noise: float,
        X: np.ndarray,
        y: np.ndarray,
        factor: np.ndarray | None = None,
        whitened: np.ndarray | None = None,
        max_size: int | None = None,
    ) -> OnlineGP:
        """A GP conditioned on (X, y) in one batch.

        ``factor`` and ``whitened`` (L and β = L⁻¹y, as ``factor`` and ``whitened_targets`` return them)
        restore a stored GP exactly instead of refactorising. ``max_size`` is the constructor's (raised to
        len(X) if smaller): the room left for growth stops there instead of at twice the data.
        """
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if X.ndim != 2 or y.shape != (X.shape[0],):
            raise ValueError(f"expected X of shape (N, d) and y of shape (N,), got {X.shape} and {y.shape}")
        n = X.shape[0]
        gp = cls(kernel, noise, capacity=max(2 * n, 64), max_size=None if max_size is None else max(max_size, n))
        if n:
            gp._dim = X.shape[1]
            gp._X = np.empty((gp._cap, gp._dim))
            gp._X[:n] = X
            gp._y[:n] = y
            gp._n = n
            if factor is not None:
                if factor.shape != (n, n):
                    raise ValueError(f"the stored factor has shape {factor.shape}, expected {(n, n)}")
                gp._L[:n, :n] = np.tril(factor)
                if whitened is not None and whitened.shape == (n,):
                    gp._beta[:n] = whitened
                else:
                    gp._beta[:n] = solve_triangular(gp._L[:n, :n], y, lower=True, check_finite=False)
            else:
                gp._refactor()
        return gp

    # ------------------------------------------------------------------ queries
    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation of f at the rows of X ``(M, d)``: two ``(M,)`` arrays.

        With no data this is the prior: mean 0 and σ = √σ². σ always lies in [0, prior σ].
        """
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        M = X.shape[0]
        prior_var = self.kernel.diag(X)
        if self._n == 0:
            return np.zeros(M), np.sqrt(prior_var)
        self._check_input(X[0])
        n = self._n
        if M <= _SMALL_BATCH:
            W = np.empty((n, M))
            for j in range(M):
                W[:, j] = self._solve_cached(X[j])[0]
        else:
            Ks = self.kernel(self._X[:n], X)
            W = _solve_lower(self._L[:n, :n], Ks)
        mean = W.T @ self._beta[:n]
        var = np.clip(prior_var - np.einsum("ij,ij->j", W, W), 0.0, prior_var)
        return mean, np.sqrt(var)

    def predict_one(self, x: np.ndarray) -> tuple[float, float]:
        """Mean and σ at one input ``(d,)``: the hot path of acting and correcting."""
        x = self._check_input(x)
        prior = self.kernel.variance
        if self._n == 0:
            return 0.0, math.sqrt(prior)
        _, ll, lb = self._solve_cached(x)
        return lb, math.sqrt(min(max(prior - ll, 0.0), prior))

    def nearest(self, x: np.ndarray) -> int:
        """The index of the training input with the largest kernel value k(x_i, x) (Alg. 3, line 3)."""
        if self._n == 0:
            raise ValueError("nearest() needs at least one training point; the GP is empty")
        x = self._check_input(x)
        inv_ls = self._compiled_inv_ls()
        if inv_ls is not None:  # stationary and decreasing with distance: the nearest in scaled distance
            return int(nearest_index(self._X, self._n, x, inv_ls))
        return int(np.argmax(self.kernel(self._X[: self._n], x[None, :])[:, 0]))

    def track(self, X: np.ndarray, with_mean: bool = True) -> TrackedGrid:
        """Keep the posterior at the fixed inputs X ``(M, d)`` up to date through every change.

        σ is kept in float32 (to about 1e-6 of the prior σ); the mean, exact in float64, costs one more row of
        M kernel values per point and an O(N·M) product when read. ``with_mean=False`` skips it.
        """
        grid = TrackedGrid(self, X, with_mean=with_mean)
        self._grids.append(grid)
        return grid

    def untrack(self, grid: TrackedGrid) -> None:
        """Stop maintaining ``grid``."""
        self._grids = [g for g in self._grids if g is not grid]

    # ------------------------------------------------------------------ internals
    def _check_input(self, x: np.ndarray) -> np.ndarray:
        # On the hot path x is already a float64 vector: skip the conversions, which cost as much as a
        # small solve. x·x is finite exactly when every entry is, unless it overflows (|x| > 1e154).
        if not (type(x) is np.ndarray and x.dtype == np.float64 and x.ndim == 1):
            x = np.asarray(x, dtype=np.float64).reshape(-1)
        if self._dim is None:
            self._dim = x.size
            self._X = np.empty((self._cap, self._dim))
        elif x.size != self._dim:
            raise ValueError(f"expected an input of dimension {self._dim}, got one of dimension {x.size}")
        if not math.isfinite(x.dot(x)) and not np.isfinite(x).all():
            raise ValueError(f"GP inputs must be finite, got {x}")
        return x

    def feed(self) -> ChangeFeed:
        """Record every change from now on, for ``apply`` on a copy of this GP (see ``ChangeFeed``)."""
        feed = ChangeFeed(self)
        self._grids.append(feed)
        return feed

    def apply(self, changes: list[tuple]) -> None:
        """Make the changes a ``ChangeFeed`` of an identical GP recorded, in order, without solving anything.

        An append costs O(N) (its row of L is given) and a deletion what ``remove`` costs; the result equals the
        recorded GP bit for bit, tracked grids included.
        """
        for change in changes:
            kind = change[0]
            if kind == "add":
                _, x, y, l_vec, d, beta = change
                x = self._check_input(x)
                n = self._n
                if l_vec.shape != (n,):
                    raise ValueError(f"a recorded append for a GP of {l_vec.size} points, applied to one of {n}")
                self._ensure_capacity(n + 1)
                self._store(x, y, l_vec, d, beta)
            elif kind == "del":
                self.remove(change[1])
            elif kind == "kernel":
                self.set_kernel(change[1])
            else:
                raise ValueError(f"unknown recorded change {kind!r}")

    def _compiled_inv_ls(self) -> np.ndarray | None:
        """The inverse length-scales per input dimension if the compiled path knows the kernel, else None."""
        if self._inv_ls is None and self.kernel.code >= 0 and self._dim is not None:
            ils = self.kernel._inv_ls
            if ils.size in (1, self._dim):
                self._inv_ls = np.broadcast_to(ils, (self._dim,)).copy()
        return self._inv_ls

    def _check_index(self, index: int) -> int:
        i = int(index)
        if not 0 <= i < self._n:
            raise IndexError(f"index {index} is out of range for a GP with {self._n} points")
        return i

    def _solve_cached(self, x: np.ndarray) -> tuple[np.ndarray, float, float]:
        """(l, l·l, l·β) with l = L⁻¹k(X, x), reused when the same x comes again before the data change.

        Alg. 2 predicts at the very state it then appends, so the append's triangular solve is free.
        """
        key = x.tobytes()
        cache = self._cache
        if cache is not None and cache[0] == self._version and cache[1] == key:
            return cache[2]
        n = self._n
        inv_ls = self._compiled_inv_ls()
        if n == 0:
            entry = (np.empty(0), 0.0, 0.0)
        elif inv_ls is not None:
            kernel = self.kernel
            entry = point_solve(self._L.T, self._X, self._beta, n, x, inv_ls, kernel.code, float(kernel.variance))
        else:
            k = self.kernel(self._X[:n], x[None, :])[:, 0]
            l_vec = forward_solve(self._L.T, n, k)
            entry = (l_vec, float(l_vec @ l_vec), float(l_vec @ self._beta[:n]))
        self._cache = (self._version, key, entry)
        return entry

    def _weights(self) -> np.ndarray:
        """α = (K + σ_n²I)⁻¹y = L⁻ᵀβ ``(N,)``, computed once per change of the data (O(N²))."""
        if self._alpha is None or self._alpha[0] != self._version:
            self._alpha = (self._version, backward_solve(self._L.T, self._n, self._beta))
        return self._alpha[1]

    def _changed(self) -> None:
        self._version += 1
        self._cache = None

    def unshare(self) -> None:
        """Hold the factor and the dictionary in newly allocated arrays of the same values.

        After a fork, every page the two processes share is copied on its first write, so the first update
        that writes across a large factor (a deletion rotates all the columns after the deleted point) would
        pay for copying each page it touches in one step: measured here, 0.28 s for a 200 MB array. Copying
        once, right after the fork, pays that before the session starts and leaves the child the only user of
        the old pages, which it then writes without copies.
        """
        n, cap = self._n, self._cap
        L = np.zeros((cap, cap), order="F")  # untouched zero pages cost nothing until written
        L[:n, :n] = self._L[:n, :n]
        self._L = L
        self._y, self._beta, self._X = self._y.copy(), self._beta.copy(), self._X.copy()

    def _ensure_capacity(self, size: int) -> None:
        if size <= self._cap:
            return
        cap = max(2 * self._cap, size)
        if self.max_size is not None:
            cap = max(min(cap, self.max_size), size)
        L = np.zeros((cap, cap), order="F")
        L[: self._n, : self._n] = self._L[: self._n, : self._n]
        self._L = L
        for name in ("_y", "_beta"):
            grown = np.zeros(cap)
            grown[: self._n] = getattr(self, name)[: self._n]
            setattr(self, name, grown)
        X = np.empty((cap, self._X.shape[1]))
        X[: self._n] = self._X[: self._n]
        self._X = X
        for grid in self._grids:
            grid._grow(cap)
        self._cap = cap

    def _refactor(self) -> None:
        n = self._n
        self._changed()
        if n == 0:
            return
        K = self.kernel(self._X[:n]) + self._noise_var * np.eye(n)
        L = cholesky(K, lower=True, check_finite=False)
        L[np.abs(L) < UNDERFLOW] = 0.0  # as the online updates do (see gpc.kernels.UNDERFLOW)
        self._L[:n, :n] = L
        self._beta[:n] = solve_triangular(self._L[:n, :n], self._y[:n], lower=True, check_finite=False)


def _solve_lower(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """L⁻¹B for a lower-triangular L ``(n, n)`` and B ``(n, m)``, by blocks of rows.

    Between blocks, entries below ``UNDERFLOW`` are set to 0. Far from the data, the solution's entries
    shrink row after row into subnormal floats, and one LAPACK call over them ran 2× slower than this
    (the Pendulum σ_h map: 16 ms against 8 ms with blocks of 64); the result differs from it by rounding
    only. That happens where covariances have underflowed to 0 (see ``gpc.kernels.UNDERFLOW``); without
    any, this is one LAPACK call. Blocks of n/8 rows for large n keep the products efficient (N = 3000,
    4096 inputs: LAPACK 0.82 s, blocks of 64 1.22 s, of 375 0.93 s).
    """
    n = L.shape[0]
    if np.all(B):  # no covariance underflowed (a Matérn's never do): nothing will decay that far
        return solve_triangular(L, B, lower=True, check_finite=False)
    X = np.array(B, dtype=np.float64)
    block = max(64, n // 8)
    for j0 in range(0, n, block):
        j1 = min(j0 + block, n)
        part = solve_triangular(L[j0:j1, j0:j1], X[j0:j1], lower=True, check_finite=False)
        part[np.abs(part) < UNDERFLOW] = 0.0
        X[j0:j1] = part
        if j1 < n:
            X[j1:] -= L[j1:, j0:j1] @ part
    return X


class TrackedGrid:
    """The posterior of an ``OnlineGP`` at fixed inputs, kept current in O(N·M) per change, applied when read.

    Create it with ``OnlineGP.track(X)``; read ``mean`` and ``std`` at any time.

    σ comes from W = L⁻¹K(X, X*) in float32 (Σ W² per column), which halves the memory each change streams.
    The mean is not taken from W: Wᵀβ in float32 loses digits where inputs nearly coincide (β is large there
    and a new row of W is a difference of nearly equal terms). It is K(X*, X)·α with α = L⁻ᵀβ instead, from
    the kernel rows k(x_i, X*) kept in float64 — exact, and only computed when read. Each point's row sits in
    a slot that a deletion frees, so deleting moves no data.
    """

    def __init__(self, gp: OnlineGP, X: np.ndarray, with_mean: bool = True) -> None:
        self._gp = gp
        self.with_mean = bool(with_mean)
        self.inputs = np.atleast_2d(np.asarray(X, dtype=np.float64)).copy()
        self.inputs.flags.writeable = False
        M = self.inputs.shape[0]
        self._prior_var = gp.kernel.diag(self.inputs)
        self._W = np.zeros((gp._cap, M), dtype=np.float32)
        self._sumsq = np.zeros(M)
        # Kernel rows by slot, the slot of each point (in the GP's order) and the free slots.
        self._K = np.zeros((gp._cap if self.with_mean else 0, M))
        self._slots: list[int] = []
        self._free: list[int] = []
        self._mean: np.ndarray | None = None  # computed on demand
        self._changes = 0
        self._pending: list[tuple] = []
        self.refresh()

    @property
    def mean(self) -> np.ndarray:
        """Posterior mean at the grid inputs ``(M,)``."""
        if not self.with_mean:
            raise AttributeError("this grid tracks σ only (created with with_mean=False)")
        self._sync()
        if self._mean is None:
            gp = self._gp
            n = gp._n
            if n == 0:
                self._mean = np.zeros(self.inputs.shape[0])
            else:
                alpha = gp._weights()
                used = len(self._slots) + len(self._free)  # slots are handed out from 0 up
                by_slot = np.zeros(used)
                by_slot[self._slots] = alpha
                self._mean = by_slot @ self._K[:used]
        return self._mean.copy()

    @property
    def std(self) -> np.ndarray:
        """Posterior standard deviation at the grid inputs ``(M,)``, in [0, prior σ]."""
        self._sync()
        return np.sqrt(np.clip(self._prior_var - self._sumsq, 0.0, self._prior_var))

    def refresh(self) -> None:
        """Recompute everything from the GP's factor: O(N²·M)."""
        self._pending = []
        gp = self._gp
        n = gp._n
        self._prior_var = gp.kernel.diag(self.inputs)
        if self._W.shape[0] < gp._cap:
            self._grow(gp._cap)
        self._W[:] = 0.0
        self._slots, self._free = list(range(n)), []
        if n:
            self._solve_columns(np.arange(self.inputs.shape[0]), self.inputs)
        self._recompute_moments(n)

    def move(self, index: np.ndarray, X: np.ndarray) -> None:
        """Track new inputs at the points ``index`` (the others keep theirs): O(N²) per point moved.

        For inputs that drift (σ_h at the policy's action, whose points move where the policy changed): the
        points that stay are kept current by the GP's changes as before, and only the moved ones are solved.
        """
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        if not index.size:
            return
        self._sync()
        gp = self._gp
        n = gp._n
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        inputs = self.inputs.copy()
        inputs[index] = X
        inputs.flags.writeable = False
        self.inputs = inputs
        self._prior_var[index] = gp.kernel.diag(X)
        self._mean = None
        if not n:
            return
        self._solve_columns(index, X)

    def _solve_columns(self, index: np.ndarray, X: np.ndarray) -> None:
        """Solve the columns ``index`` of W (and set their kernel rows) for the inputs X, a block at a time.

        The kernel's temporaries and the solve are N × block in float64: blocks of at most ``_BLOCK_BYTES``
        keep them small beside the grid (at N = 5000, the 1024 columns of the σ_h map at once took ~200 MB),
        and each still reads L once for hundreds of columns.
        """
        gp = self._gp
        n = gp._n
        L = gp._L[:n, :n]
        block = max(1, _BLOCK_BYTES // (8 * n))
        for start in range(0, index.size, block):
            cols, Xb = index[start : start + block], X[start : start + block]
            Ks = gp.kernel(gp._X[:n], Xb)
            if self.with_mean:
                used = len(self._slots) + len(self._free)  # by slot: a refresh's slots are the GP's order
                if used == n and self._slots == list(range(n)):
                    self._K[:n, cols] = Ks
                else:
                    by_slot = np.zeros((used, cols.size))
                    by_slot[self._slots] = Ks
                    self._K[:used, cols] = by_slot
            W = _flushed(_solve_lower(L, Ks))
            del Ks
            self._W[:n, cols] = W
            self._sumsq[cols] = np.einsum("ij,ij->j", W, W, dtype=np.float64)

    def _recompute_moments(self, n: int) -> None:
        W = self._W[:n]
        self._mean = None
        self._sumsq = np.einsum("ij,ij->j", W, W, dtype=np.float64)
        self._changes = 0

    # The GP reports every change at once; the grid replays them when it is read. Consecutive appends then
    # become one matrix product (BLAS-3, the grid's rows read once) instead of one gemv per append.
    def _append(self, x: np.ndarray, l_vec: np.ndarray, d: float, n: int) -> None:
        self._pending.append(("add", x.copy(), l_vec, d, n))

    def _delete(self, n: int, i: int, cc: np.ndarray, ss: np.ndarray) -> None:
        self._pending.append(("del", n, i, cc, ss))

    def _sync(self) -> None:
        pending, self._pending = self._pending, []
        if not pending:
            return
        self._mean = None
        start = 0
        while start < len(pending):
            if pending[start][0] == "del":
                _, n, i, cc, ss = pending[start]
                self._replay_delete(n, i, cc, ss)
                start += 1
                continue
            stop = start
            while stop < len(pending) and pending[stop][0] == "add":
                stop += 1
            self._replay_appends(pending[start:stop])
            start = stop
        if self._changes >= _GRID_REFRESH_EVERY:
            self._recompute_moments(self._gp._n)

    def _new_slot(self) -> int:
        slot = self._free.pop() if self._free else len(self._slots)
        self._slots.append(slot)
        return slot

    def _replay_appends(self, adds: list) -> None:
        n0 = adds[0][4]
        b = len(adds)
        gp = self._gp
        inv_ls = gp._compiled_inv_ls()
        M = self._W.shape[1]
        if inv_ls is not None and (b - 1) * n0 * M <= _ONE_BY_ONE:
            # One append (the common case: a read after every correction), or a few on a small grid: the new
            # row of W is (k(x, X*) − W[:n]ᵀl) / d, the kernel row in one compiled pass and the product in
            # BLAS. The batched form below reads W once for all of them but pays for several numpy calls.
            for _, x, l_vec, d, n in adds:
                k = self._K[self._new_slot()] if self.with_mean else np.empty(M)
                kernel_row(self.inputs, x, inv_ls, gp.kernel.code, float(gp.kernel.variance), k)
                r = k - l_vec.astype(np.float32) @ self._W[:n] if n else k
                store_row(self._W[n], r, d, self._sumsq, _FLUSH32)
            self._changes += b
            return
        X = np.array([a[1] for a in adds])
        L_ba = np.array([a[2][:n0] for a in adds]).reshape(b, n0)
        L_bb = np.zeros((b, b))
        for t, a in enumerate(adds):
            L_bb[t, :t] = a[2][n0 : n0 + t]
            L_bb[t, t] = a[3]
        R = gp.kernel(X, self.inputs)
        if self.with_mean:
            for t in range(b):
                self._K[self._new_slot()] = R[t]
        if n0:
            R -= _flushed(L_ba) @ self._W[:n0]
        W_b = _flushed(solve_triangular(L_bb, R, lower=True, check_finite=False))
        self._W[n0 : n0 + b] = W_b
        self._sumsq += np.einsum("ij,ij->j", W_b, W_b, dtype=np.float64)
        self._changes += b

    def _replay_delete(self, n: int, i: int, cc: np.ndarray, ss: np.ndarray) -> None:
        rotate_rows(self._W, n, i, cc, ss, _FLUSH32)
        # The rotations are orthogonal over rows i..n-1, so the sums only lose the row that falls off.
        dropped = self._W[n - 1].astype(np.float64)
        self._sumsq -= dropped * dropped
        self._W[n - 1] = 0.0
        if self.with_mean:
            self._free.append(self._slots.pop(i))
        self._changes += 1

    def _grow(self, cap: int) -> None:
        W = np.zeros((cap, self._W.shape[1]), dtype=np.float32)
        W[: self._W.shape[0]] = self._W
        self._W = W
        if self.with_mean:
            K = np.zeros((cap, self._K.shape[1]))
            K[: self._K.shape[0]] = self._K
            self._K = K


class ChangeFeed:
    """The changes of an ``OnlineGP`` since the last ``drain``, for ``OnlineGP.apply`` on a copy.

    Create it with ``OnlineGP.feed()``. An append is recorded as (x, y, the new row l of L, its diagonal d, the
    new entry of β): what the GP computed for it, O(N) numbers. A deletion is its index (the copy repeats the
    O(N²) downdate, which is exact and needs no solve). A new kernel is the kernel.
    """

    def __init__(self, gp: OnlineGP) -> None:
        self._gp = gp
        self._changes: list[tuple] = []

    def drain(self) -> list[tuple]:
        """The changes recorded since the last call, oldest first."""
        changes, self._changes = self._changes, []
        return changes

    def close(self) -> None:
        """Stop recording."""
        self._gp.untrack(self)
        self._changes = []

    # The GP's notifications (those of a TrackedGrid).
    def _append(self, x: np.ndarray, l_vec: np.ndarray, d: float, n: int) -> None:
        gp = self._gp
        self._changes.append(("add", x.copy(), float(gp._y[n]), np.array(l_vec[:n]), float(d), float(gp._beta[n])))

    def _delete(self, n: int, i: int, cc: np.ndarray, ss: np.ndarray) -> None:
        self._changes.append(("del", i))

    def refresh(self) -> None:
        """The GP's kernel changed (and it refactorised)."""
        self._changes.append(("kernel", self._gp.kernel))

    def _grow(self, cap: int) -> None:
        pass


def _flushed(W: np.ndarray) -> np.ndarray:
    """W in float32 with entries below ``_FLUSH32`` in magnitude set to 0."""
    W = W.astype(np.float32)
    W[np.abs(W) < _FLUSH32] = 0.0
    return W


def load_compiled() -> None:
    """Load every compiled routine that GPs and their tracked grids use, by running each once on a small GP.

    numba compiles (or loads from its cache) a routine the first time it is called, and what that loads (LLVM's
    code and the machine code) is private to the process. A process that forks a worker which draws maps from
    tracked grids calls this first, so that the worker shares that code instead of loading its own: measured
    on Lunar Lander with 300-point dictionaries, 55 MB less proportional memory for the two processes together.
    """
    from gpc.kernels import Matern, SquaredExponential

    rng = np.random.default_rng(0)
    for kernel in (Matern(1.0, np.ones(3), nu=1.5), SquaredExponential(1.0, np.ones(3))):
        gp = OnlineGP(kernel, 0.1)
        grids = [gp.track(rng.normal(size=(20, 3))), gp.track(rng.normal(size=(20, 3)), with_mean=False)]
        for batch in (1, 1, 4):  # one append at a time, then several replayed as one product
            for _ in range(batch):
                gp.add(rng.normal(size=3), 0.5)
            for grid in grids:
                _ = grid.std
        gp.replace(gp.nearest(rng.normal(size=3)), rng.normal(size=3), 0.1)
        for grid in grids:
            _ = grid.std
        _ = grids[0].mean
        grids[1].move(np.array([0, 1]), rng.normal(size=(2, 3)))
        gp.predict(rng.normal(size=(12, 3)))
