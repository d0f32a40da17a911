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
and its entry of β; a deletion's index and rotations), and ``OnlineGP.apply`` makes the same change to a copy of
the GP from them without any solve, bit for bit: this is how a process that draws the maps mirrors a learner it
does not run. The copy need not hold a factor of its own: ``share`` puts the factor in memory that a forked
process sees, ``follow`` makes the forked copy keep only the O(N) data and its grids from the changes, and it
reads the shared factor (to solve a grid's columns afresh) under a sequence lock, only while the factor is at the
copy's own version.
"""

from __future__ import annotations

import math
import mmap
import os

import numpy as np
from scipy.linalg import cholesky, solve_triangular

from gpc._linalg import (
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

__all__ = ["ChangeFeed", "OnlineGP", "SharedFactor", "TrackedGrid", "load_compiled"]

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
        # The room the arrays have: the capacity, or while the factor is shared its whole budget. The capacity is
        # kept as if it were not shared (it decides how LAPACK is handed the factor: see ``_factor_view``).
        self._room = self._cap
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
        self._shared: SharedFactor | None = None  # the factor's block of shared memory (``share``), or None
        self._follows = False  # a copy that takes its changes from ``apply`` and reads the shared factor
        self._snapshot: np.ndarray | None = None  # the factor as shared, for a follower's first grids
        self._snapshot_version = -1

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
        """Append a point whose new row of L (l, d) and entry of β are known; capacity must be there.

        A follower leaves the factor alone: the GP it follows has written that row already.
        """
        n = self._n
        if not self._follows:
            self._begin_write()
            self._L[n, :n] = l_vec
            self._L[n, n] = d
        self._beta[n] = beta
        self._X[n] = x
        self._y[n] = y
        for grid in self._grids:
            grid._append(x, l_vec, d, n)
        self._n = n + 1
        self._changed()
        self._end_write()

    def remove(self, index: int) -> None:
        """Delete observation ``index``; O(N²). Later points move down by one."""
        if self._follows:
            raise RuntimeError("a GP that follows a shared factor changes only through apply()")
        n = self._n
        i = self._check_index(index)
        cached = self._cache if self._cache is not None and self._cache[0] == self._version else None
        self._begin_write()
        cc, ss = cholesky_delete(self._L.T, n, i)
        self._deleted(n, i, cc, ss)
        self._end_write()
        if cached is not None:
            # L⁻¹k(X, x) for the point about to replace this one follows the deletion like any W = L⁻¹B
            # (the same rotations), in O(N) instead of a fresh O(N²) solve.
            l_vec = cached[2][0].copy()
            rotate_vector(l_vec, n, i, cc, ss)
            l_vec = l_vec[: n - 1]
            lb = float(l_vec @ self._beta[: n - 1])
            self._cache = (self._version, cached[1], (l_vec, float(l_vec @ l_vec), lb))

    def _deleted(self, n: int, i: int, cc: np.ndarray, ss: np.ndarray) -> None:
        """What a deletion of point i changes beside the factor, given its rotations: β, the data and the grids."""
        rotate_vector(self._beta, n, i, cc, ss)
        for grid in self._grids:
            grid._delete(n, i, cc, ss)
        self._beta[n - 1] = 0.0
        self._X[i : n - 1] = self._X[i + 1 : n]
        self._y[i : n - 1] = self._y[i + 1 : n]
        self._n = n - 1
        self._changed()

    def replace(self, index: int, x: np.ndarray, y: float) -> int:
        """Replace observation ``index`` by (x, y); O(N²).

        The new point goes to the end of the data (the order is the order of the last change), so the
        returned index is N − 1.
        """
        x = self._check_input(x)
        self.remove(index)
        return self._append(x, float(y))

    def set_kernel(self, kernel: Kernel, whitened: np.ndarray | None = None) -> None:
        """Change the kernel and refactorise: O(N³), the one change that cannot be done in O(N²).

        A follower is given the new β = L⁻¹y (``whitened``) with the kernel: its factor is refactorised by the GP
        it follows.
        """
        self.kernel = kernel
        self._noise_var = max(self.noise**2, NOISE_FLOOR * kernel.variance)
        self._inv_ls = None
        if self._follows:
            if whitened is None:
                raise ValueError("a GP that follows a shared factor needs the new whitened targets with its kernel")
            self._beta[: self._n] = whitened
            self._changed()
        else:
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
            W = _solve_lower(self._factor_view(), Ks)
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
            self._X = np.empty((self._room, self._dim))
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

        An append costs O(N) (its row of L is given) and a deletion what ``remove`` costs, or for a follower
        O(N) (its rotations are given, and the factor is the shared one); the result equals the recorded GP bit for
        bit, tracked grids included.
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
                if self._follows:
                    _, i, cc, ss = change
                    n = self._n
                    i = self._check_index(i)
                    if cc.shape != (n - 1 - i,):
                        raise ValueError(f"a recorded deletion for a GP of {cc.size + i + 1} points, applied to "
                                         f"one of {n}")
                    self._deleted(n, i, cc, ss)
                else:
                    self.remove(change[1])
            elif kind == "kernel":
                self.set_kernel(change[1], change[2] if self._follows else None)
            else:
                raise ValueError(f"unknown recorded change {kind!r}")

    # ------------------------------------------------------------------ a factor shared with a forked process
    def share(self, snapshot: bool = False) -> bool:
        """Move the factor into memory that a process forked from this one sees (``SharedFactor``).

        Room is made for the GP's budget (``max_size``) at once, so that the factor never moves while it is
        shared; pages not written to take no memory. Every change of the factor then happens under a sequence
        lock that a follower reads (``follow``). False, and nothing changes, for a GP without a budget.

        ``snapshot`` keeps the factor as it is now in memory of this process's own, for the forked copy: it reads
        that until its first change, so that it builds its grids at once whatever the owner does meanwhile (the
        owner drops its reference with ``release`` after the fork, and the pages are the copy's alone). For
        small factors: the snapshot is the factor's size again.

        The factor stays there until ``unshare``: a process forked from this one later maps it too, and a change
        of the GP made there would be made here as well (a forked copy that changes it must ``unshare`` first).
        """
        if self._follows or self.max_size is None:
            return False
        n = self._n
        cap = max(self.max_size, n)
        self._snapshot = None
        if snapshot:
            self._snapshot = np.array(self._L[:n, :n], order="F") if self._shared else self._L
        if self._shared is None:
            block = SharedFactor(cap)
            block.factor[:n, :n] = self._L[:n, :n]
            self._L = block.factor
            for name in ("_y", "_beta"):
                grown = np.zeros(cap)
                grown[:n] = getattr(self, name)[:n]
                setattr(self, name, grown)
            if self._dim is not None:
                X = np.empty((cap, self._X.shape[1]))
                X[:n] = self._X[:n]
                self._X = X
            self._room = cap
            self._shared = block
        self._shared.header[:] = (0, self._version, 1)
        return True

    def release(self) -> None:
        """After the fork: drop this process's reference to the snapshot ``share(snapshot=True)`` kept."""
        self._snapshot = None

    def follow(self) -> None:
        """Take every change from ``apply`` from now on and read the factor from the GP this one was forked from.

        For the copy of a ``share``d GP in a forked process: it keeps its data, its whitened targets and its
        tracked grids current from the changes alone (O(N) each, plus what the grids cost) and never writes the
        factor. It reads the factor only to solve grid columns afresh, and only while the factor is at its own
        version (the sequence lock: a change under way, or one it has not been given yet, makes it wait).
        """
        if self._shared is None:
            raise ValueError("follow() needs a GP whose factor is shared (share() before the fork)")
        self._follows = True
        self._cache = None
        self._snapshot_version = self._version

    def _begin_write(self) -> None:
        if self._shared is not None:
            self._shared.header[0] += 1  # odd: a change under way

    def _end_write(self) -> None:
        if self._shared is not None and not self._follows:
            header = self._shared.header
            header[1] = self._version
            header[0] += 1  # even again, with the version the factor now has

    def _readable_factor(self) -> np.ndarray:
        """The factor to read: a follower's snapshot while it is at the snapshot's version, else the factor."""
        if self._snapshot is not None:
            if self._version == self._snapshot_version:
                return self._snapshot
            self._snapshot = None  # the first change made it stale: its pages go back to the system
        return self._L

    def _read_begin(self) -> int | None:
        """A token for reading the factor now, or None while a follower's factor is not at its own version."""
        if not self._follows or self._readable_factor() is not self._L:
            return -1
        header = self._shared.header
        seq = int(header[0])
        if seq & 1 or int(header[1]) != self._version or not header[2]:
            return None
        return seq

    def _read_valid(self, token: int) -> bool:
        """Whether the factor stayed as it was since ``_read_begin`` gave ``token`` (what was read is whole)."""
        return token < 0 or int(self._shared.header[0]) == token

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

        A shared factor (``share``) becomes this process's own again: a follower reads it no more.
        """
        n, cap = self._n, self._cap
        L = np.zeros((cap, cap), order="F")  # untouched zero pages cost nothing until written
        L[:n, :n] = self._L[:n, :n]
        self._L = L
        self._y, self._beta, self._X = self._y[:cap].copy(), self._beta[:cap].copy(), self._X[:cap].copy()
        self._room = cap
        if self._shared is not None:
            if not self._follows:
                self._shared.header[2] = 0  # detached: a follower's reads fail from now on
            self._shared = None
        self._follows = False

    def _ensure_capacity(self, size: int) -> None:
        if size <= self._cap:
            return
        cap = max(2 * self._cap, size)
        if self.max_size is not None:
            cap = max(min(cap, self.max_size), size)
        if cap <= self._room:  # a shared factor has room for its budget: the capacity grows, nothing moves
            for grid in self._grids:
                grid._grow(cap)
            self._cap = cap
            return
        if self._shared is not None:  # beyond the budget it was shared for: the factor moves, and is no longer shared
            if self._follows:
                raise ValueError(f"a GP that follows a shared factor of {self._room} points cannot hold {size}")
            self._shared.header[2] = 0
            self._shared = None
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
        self._cap = self._room = cap

    def _factor_view(self) -> np.ndarray:
        """L[:n, :n] laid out for LAPACK as it is when the factor is not shared, so that the bits do not change.

        scipy hands LAPACK a whole (Fortran-ordered) factor as it is and a corner of a larger one transposed, and
        the two solves round differently; a full GP's factor is whole, and a shared one is always a corner of
        the room made for its budget, so it is copied whole where an unshared one would be.
        """
        n = self._n
        L = self._L[:n, :n]
        return np.asfortranarray(L) if n == self._cap else L

    def _refactor(self) -> None:
        n = self._n
        self._begin_write()
        self._changed()
        if n:
            K = self.kernel(self._X[:n]) + self._noise_var * np.eye(n)
            L = cholesky(K, lower=True, check_finite=False)
            L[np.abs(L) < UNDERFLOW] = 0.0  # as the online updates do (see gpc.kernels.UNDERFLOW)
            self._L[:n, :n] = L
            self._beta[:n] = solve_triangular(self._factor_view(), self._y[:n], lower=True, check_finite=False)
        self._end_write()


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

    It holds W = L⁻¹K(X, X*) and Σ W² per column: mean = Wᵀβ and var = k(x*, x*) − Σ W². A grid with the mean
    keeps W in float64: where inputs nearly coincide β is large and a new row of W is a difference of nearly equal
    terms, and Wᵀβ in float32 loses digits there (in float64 it agrees with K(X*, X)·α to the same ~1e-13 of the
    action range). A grid of σ only keeps W in float32, which halves the memory each change streams (σ to about
    1e-6 of the prior σ). W has a row for every point the GP may hold, taken from memory as zeros that cost
    nothing until written: its memory follows N, and growing never copies it.

    A grid of a GP that follows a shared factor (``OnlineGP.follow``) solves columns afresh (``refresh``,
    ``move``) only while it can read that factor at its own version, a block of columns at a time: the columns
    it could not solve yet are solved when ``complete`` is next asked, and until then the grid is incomplete.
    """

    def __init__(self, gp: OnlineGP, X: np.ndarray, with_mean: bool = True) -> None:
        self._gp = gp
        self.with_mean = bool(with_mean)
        self.inputs = np.atleast_2d(np.asarray(X, dtype=np.float64)).copy()
        self.inputs.flags.writeable = False
        M = self.inputs.shape[0]
        self._dtype = np.float64 if self.with_mean else np.float32
        self._tiny = UNDERFLOW if self.with_mean else _FLUSH32
        self._prior_var = gp.kernel.diag(self.inputs)
        rows = gp._cap if gp.max_size is None else max(gp.max_size, gp._cap)
        self._W = np.zeros((rows, M), dtype=self._dtype)  # zero pages: the rows beyond N take no memory
        self._sumsq = np.zeros(M)
        self._unsolved = np.arange(0)
        self._block: int | None = None  # a follower's columns per solve, once the factor changed during one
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
            self._mean = self._W[:n].T @ gp._beta[:n] if n else np.zeros(self.inputs.shape[0])
        return self._mean.copy()

    @property
    def std(self) -> np.ndarray:
        """Posterior standard deviation at the grid inputs ``(M,)``, in [0, prior σ]."""
        self._sync()
        return np.sqrt(np.clip(self._prior_var - self._sumsq, 0.0, self._prior_var))

    @property
    def nbytes(self) -> int:
        """The memory its N rows of W take (what grows with the GP)."""
        return self._gp._n * self._W.shape[1] * self._W.itemsize

    def complete(self) -> bool:
        """Solve what is left unsolved while the factor can be read; True when every column is current."""
        if not self._unsolved.size:
            return True
        self._sync()  # first the changes so far: the columns solved now are at the GP's version
        solved = self._solve_columns(self._unsolved, self.inputs[self._unsolved])
        self._unsolved = self._unsolved[solved:]
        return not self._unsolved.size

    def refresh(self) -> None:
        """Recompute everything from the GP's factor: O(N²·M) (a follower's grid: see ``complete``)."""
        self._pending = []
        gp = self._gp
        self._prior_var = gp.kernel.diag(self.inputs)
        if self._W.shape[0] < gp._cap:
            self._grow(gp._cap)
        self._mean = None
        self._changes = 0
        self._sumsq = np.zeros(self.inputs.shape[0])
        self._unsolved = np.arange(self.inputs.shape[0])
        self.complete()

    def move(self, index: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Track new inputs at the points ``index`` (the others keep theirs): O(N²) per point moved.

        For inputs that drift (σ_h at the policy's action, whose points move where the policy changed): the
        points that stay are kept current by the GP's changes as before, and only the moved ones are solved.

        Returns:
            The points that moved: all of ``index``, or for a follower's grid those it could solve now (the others
            keep their inputs, still exact for them, and may be moved later).
        """
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        self._sync()  # the changes so far first: the columns solved now are at the GP's version
        if not index.size or not self.complete():
            return index[:0]
        solved = self._solve_columns(index, X) if self._gp._n else index.size
        moved = index[:solved]
        inputs = self.inputs.copy()
        inputs[moved] = X[:solved]
        inputs.flags.writeable = False
        self.inputs = inputs
        self._prior_var[moved] = self._gp.kernel.diag(X[:solved])
        self._mean = None
        return moved

    def keep(self, columns: np.ndarray) -> None:
        """Track only the inputs ``columns`` (a subset of these) from now on: nothing is solved again."""
        columns = np.asarray(columns, dtype=np.int64).reshape(-1)
        self._sync()
        n = self._gp._n
        W = np.zeros((self._W.shape[0], columns.size), dtype=self._dtype)
        W[:n] = self._W[:n, columns]
        self._W = W
        self._sumsq = self._sumsq[columns]
        self._prior_var = self._prior_var[columns]
        position = np.full(self.inputs.shape[0], -1)
        position[columns] = np.arange(columns.size)
        unsolved = position[self._unsolved]
        self._unsolved = unsolved[unsolved >= 0]
        inputs = self.inputs[columns]
        inputs.flags.writeable = False
        self.inputs = inputs
        self._mean = None

    def _solve_columns(self, index: np.ndarray, X: np.ndarray) -> int:
        """Solve the columns ``index`` of W for the inputs X, a block at a time; how many (from the first) were.

        The kernel's temporaries and the solve are N × block in float64: blocks of at most ``_BLOCK_BYTES``
        keep them small beside the grid (at N = 5000, the 1024 columns of the σ_h map at once took ~200 MB),
        and each still reads L once for hundreds of columns. A follower's grid stops at the first block for which
        the shared factor was not at its version or changed while it was read.
        """
        gp = self._gp
        n = gp._n
        if not n:
            self._sumsq[index] = 0.0
            return index.size
        largest = max(1, _BLOCK_BYTES // (8 * n))
        done = 0
        while done < index.size:
            # A follower's block halves each time the factor changed while it was solved, and doubles back after
            # each that was not: blocks come to fit between the changes, however slowly this process runs.
            block = min(largest, self._block or largest)
            token = gp._read_begin()
            if token is None:
                break
            cols, Xb = index[done : done + block], X[done : done + block]
            try:
                with np.errstate(all="ignore"):  # a factor read while it changed may hold anything
                    Ks = gp.kernel(gp._X[:n], Xb)
                    W = _solve_lower(gp._readable_factor()[:n, :n], Ks)
                whole = gp._read_valid(token)
            except (np.linalg.LinAlgError, ValueError):
                if gp._read_valid(token):
                    raise
                whole = False
            if not whole:
                self._block = max(1, block // 2)
                break
            self._block = min(largest, 2 * block) if self._block else None
            del Ks
            W = _flushed(W) if self._dtype is np.float32 else W
            self._W[:n, cols] = W
            self._sumsq[cols] = np.einsum("ij,ij->j", W, W, dtype=np.float64)
            done += cols.size
        return done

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

    def _replay_appends(self, adds: list) -> None:
        n0 = adds[0][4]
        b = len(adds)
        gp = self._gp
        inv_ls = gp._compiled_inv_ls()
        M = self._W.shape[1]
        if self._W.shape[0] < n0 + b:  # a GP without a budget grew
            self._grow(max(gp._cap, n0 + b))
        if inv_ls is not None and (b - 1) * n0 * M <= _ONE_BY_ONE:
            # One append (the common case: a read after every correction), or a few on a small grid: the new
            # row of W is (k(x, X*) − W[:n]ᵀl) / d, the kernel row in one compiled pass and the product in
            # BLAS. The batched form below reads W once for all of them but pays for several numpy calls.
            k = np.empty(M)
            for _, x, l_vec, d, n in adds:
                kernel_row(self.inputs, x, inv_ls, gp.kernel.code, float(gp.kernel.variance), k)
                r = k - (l_vec if self.with_mean else l_vec.astype(np.float32)) @ self._W[:n] if n else k
                store_row(self._W[n], r, d, self._sumsq, self._tiny)
            self._changes += b
            return
        X = np.array([a[1] for a in adds])
        L_ba = np.array([a[2][:n0] for a in adds]).reshape(b, n0)
        L_bb = np.zeros((b, b))
        for t, a in enumerate(adds):
            L_bb[t, :t] = a[2][n0 : n0 + t]
            L_bb[t, t] = a[3]
        R = gp.kernel(X, self.inputs)
        if n0:
            R -= (_flushed(L_ba) if self._dtype is np.float32 else L_ba) @ self._W[:n0]
        W_b = solve_triangular(L_bb, R, lower=True, check_finite=False)
        W_b = _flushed(W_b) if self._dtype is np.float32 else W_b
        self._W[n0 : n0 + b] = W_b
        self._sumsq += np.einsum("ij,ij->j", W_b, W_b, dtype=np.float64)
        self._changes += b

    def _replay_delete(self, n: int, i: int, cc: np.ndarray, ss: np.ndarray) -> None:
        rotate_rows(self._W, n, i, cc, ss, self._tiny)
        # The rotations are orthogonal over rows i..n-1, so the sums only lose the row that falls off.
        dropped = self._W[n - 1].astype(np.float64)
        self._sumsq -= dropped * dropped
        self._W[n - 1] = 0.0
        self._changes += 1

    def _grow(self, cap: int) -> None:
        if cap <= self._W.shape[0]:
            return
        W = np.zeros((cap, self._W.shape[1]), dtype=self._dtype)
        n = self._gp._n
        W[:n] = self._W[:n]
        self._W = W


class SharedFactor:
    """A block of memory that processes forked from this one see: a sequence lock and a factor L ``(cap, cap)``.

    The block has no name (a ``memfd`` on Linux, else an anonymous shared mapping): nothing is left in
    ``/dev/shm`` or anywhere else however the processes end, and the kernel frees it when the last process that
    maps it exits or drops it. Its pages take memory once written, and once for all the processes that map it.

    ``header`` holds [sequence, version, live]: the owner makes the sequence odd while it changes the factor and
    even when done, with the GP's version (its count of changes) beside it; live is 0 once the owner stopped
    sharing. A reader that saw the same even sequence before and after reading, at its own version, read a whole
    factor. (The stores and loads are plain: x86-64 keeps them in program order, which the lock relies on.)
    """

    HEADER_BYTES = 64

    def __init__(self, cap: int) -> None:
        size = self.HEADER_BYTES + 8 * cap * cap
        if hasattr(os, "memfd_create"):
            fd = os.memfd_create("gpc-factor", os.MFD_CLOEXEC)
            try:
                os.ftruncate(fd, size)
                self.buffer = mmap.mmap(fd, size, flags=mmap.MAP_SHARED, prot=mmap.PROT_READ | mmap.PROT_WRITE)
            finally:
                os.close(fd)  # the mapping keeps the memory; no descriptor is left to inherit or leak
        else:
            self.buffer = mmap.mmap(-1, size, flags=mmap.MAP_SHARED)
        self.header = np.ndarray((3,), dtype=np.int64, buffer=self.buffer)
        self.factor = np.ndarray((cap, cap), dtype=np.float64, buffer=self.buffer, offset=self.HEADER_BYTES,
                                 order="F")


class ChangeFeed:
    """The changes of an ``OnlineGP`` since the last ``drain``, for ``OnlineGP.apply`` on a copy.

    Create it with ``OnlineGP.feed()``. An append is recorded as (x, y, the new row l of L, its diagonal d, the
    new entry of β): what the GP computed for it, O(N) numbers. A deletion is its index and the cosines and sines
    of its rotations (a copy with a factor of its own repeats the O(N²) downdate, which is exact and needs no
    solve; a follower of a shared factor applies the rotations to its β and grids, O(N) each). A new kernel is
    the kernel and the new β.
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
        self._changes.append(("del", i, cc, ss))  # the rotations are new arrays of each deletion's own

    def refresh(self) -> None:
        """The GP's kernel changed (and it refactorised)."""
        gp = self._gp
        self._changes.append(("kernel", gp.kernel, gp._beta[: gp._n].copy()))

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
