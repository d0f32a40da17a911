"""Compiled O(N²) Cholesky kernels for the online GP.

The lower factor L lives in the top-left ``n × n`` corner of a larger buffer (room to grow without copying),
stored column by column (Fortran order). These kernels receive its transpose U = Lᵀ, a row-major view in
which each column of L is one contiguous row: every O(N²) loop below then streams contiguous memory and
vectorises. Written with numba because a Python-level loop of numpy calls over N columns costs about five
times as much as the same loop compiled.

Deleting point i from K = L Lᵀ (Seeger, "Low rank updates for the Cholesky decomposition", 2004):
with L = [[L11, 0, 0], [l21ᵀ, l22, 0], [L31, l32, L33]], the factor without row and column i is
[[L11, 0], [L31, L33']] where L33' L33'ᵀ = L33 L33ᵀ + l32 l32ᵀ, a rank-one update done with Givens
rotations, one per column of L33 (LINPACK's ``dchud`` order). The rotations are returned so that anything
expressed as L⁻¹·B (the whitened targets, tracked grids) can be carried along with O(1) work per entry.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gpc.kernels import UNDERFLOW

__all__ = [
    "FASTMATH",
    "KERNEL_CODES",
    "cholesky_delete",
    "forward_solve",
    "kernel_row",
    "kernel_solve",
    "link",
    "nearest_index",
    "point_solve",
    "rotate_rows",
    "rotate_vector",
    "store_row",
]

FASTMATH: set[str] | bool = {"nnan", "ninf", "nsz"}
"""LLVM's fast-math flags of the kernels: none that changes rounding.

Reassociation (``reassoc``, part of ``fastmath=True``) lets LLVM reorder sums, and the order it picks differed
between a kernel compiled in the session and the same kernel read from numba's cache: a session run while the
kernels compiled (the first after install, an empty ``NUMBA_CACHE_DIR``) learned another policy than its replay.
``contract`` (fused multiply-add), ``arcp`` and ``afn`` change rounding too, and FMA depends on the CPU. What is
left assumes only that no value is NaN or infinite and ignores the sign of zero; ``benchmarks/gp_update.py
--fastmath`` measures what the reordering would save.
"""

# Kernels the fused single-point path knows: squared exponential and the closed-form Matérns.
KERNEL_CODES = {"se": 0, "matern0.5": 1, "matern1.5": 2, "matern2.5": 3}


@njit(cache=True, nogil=True, fastmath=FASTMATH, inline="always")
def _axpy4(y: np.ndarray, r0: np.ndarray, r1: np.ndarray, r2: np.ndarray, r3: np.ndarray,
           v0: float, v1: float, v2: float, v3: float) -> None:  # pragma: no cover - compiled
    # Slices indexed from 0 (not a loop over an offset range): the form LLVM vectorises.
    for t in range(y.size):
        y[t] -= r0[t] * v0 + r1[t] * v1 + r2[t] * v2 + r3[t] * v3


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def forward_solve(U: np.ndarray, n: int, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Solve L[:n, :n] x = b[:n] for x, given U = Lᵀ (column-oriented forward substitution).

    Four columns of L at a time: each pass over the remaining right-hand side subtracts four of them,
    so the vector is read a quarter as often while L itself is read exactly once. Entries of x below
    UNDERFLOW in magnitude are set to 0, so that nothing subnormal reaches the factor (see gpc.kernels).
    """
    x = b[:n].copy()
    j = 0
    while j + 3 < n:
        for q in range(4):
            v = x[j + q] / U[j + q, j + q]
            v = v if abs(v) >= UNDERFLOW else 0.0
            x[j + q] = v
            for p in range(q + 1, 4):
                x[j + p] -= U[j + q, j + p] * v
        _axpy4(x[j + 4 : n], U[j, j + 4 : n], U[j + 1, j + 4 : n], U[j + 2, j + 4 : n], U[j + 3, j + 4 : n],
               x[j], x[j + 1], x[j + 2], x[j + 3])
        j += 4
    while j < n:
        v = x[j] / U[j, j]
        v = v if abs(v) >= UNDERFLOW else 0.0
        x[j] = v
        for t in range(j + 1, n):
            x[t] -= U[j, t] * v
        j += 1
    return x


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def kernel_row(
    G: np.ndarray, x: np.ndarray, inv_ls: np.ndarray, code: int, variance: float, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """k(x, G) into ``out`` ``(M,)`` for a kernel of KERNEL_CODES: one pass, no temporaries.

    Values below UNDERFLOW·σ² are 0, as in ``gpc.kernels``: no subnormals reach a solve.
    """
    for t in range(G.shape[0]):
        r2 = 0.0
        for c in range(x.size):
            u = (G[t, c] - x[c]) * inv_ls[c]
            r2 += u * u
        if code == 0:
            out[t] = variance * math.exp(-0.5 * r2)
        else:
            r = math.sqrt(r2)
            if code == 1:
                out[t] = variance * math.exp(-r)
            elif code == 2:
                u = math.sqrt(3.0) * r
                out[t] = variance * (1.0 + u) * math.exp(-u)
            else:
                u = math.sqrt(5.0) * r
                out[t] = variance * (1.0 + u + u * u / 3.0) * math.exp(-u)
        if out[t] < UNDERFLOW * variance:
            out[t] = 0.0


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def kernel_solve(
    U: np.ndarray, X: np.ndarray, n: int, x: np.ndarray, inv_ls: np.ndarray, code: int, variance: float
) -> np.ndarray:  # pragma: no cover - compiled
    """L[:n, :n]⁻¹ k(X[:n], x) (given U = Lᵀ): the kernel column (``code`` from KERNEL_CODES) and its solve.

    This is the whole cost of a single-point prediction; fusing it avoids a handful of numpy calls whose
    overhead is comparable to the O(N²) solve itself for N in the hundreds.
    """
    k = np.empty(n)
    kernel_row(X[:n], x, inv_ls, code, variance, k)
    return forward_solve(U, n, k)


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def point_solve(
    U: np.ndarray,
    X: np.ndarray,
    beta: np.ndarray,
    n: int,
    x: np.ndarray,
    inv_ls: np.ndarray,
    code: int,
    variance: float,
) -> tuple[np.ndarray, float, float]:  # pragma: no cover - compiled
    """The solve l = L⁻¹k(X[:n], x) with l·l and l·β: all that one prediction or append needs, in one call.

    σ²(x) = k(x, x) − l·l and μ(x) = l·β; an append extends L by the row [lᵀ, √(k(x, x) + σ_n² − l·l)].
    U = Lᵀ as in ``forward_solve``.
    """
    l_vec = kernel_solve(U, X, n, x, inv_ls, code, variance)
    ll = 0.0
    lb = 0.0
    for i in range(n):
        ll += l_vec[i] * l_vec[i]
        lb += l_vec[i] * beta[i]
    return l_vec, ll, lb


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def store_row(
    row: np.ndarray, r: np.ndarray, d: float, sumsq: np.ndarray, tiny: float
) -> None:  # pragma: no cover - compiled
    """Write w = r / d to ``row`` (entries below ``tiny`` in magnitude as 0) and add w² to ``sumsq``."""
    for t in range(r.size):
        w = r[t] / d
        w = w if abs(w) >= tiny else 0.0
        row[t] = w
        w = np.float64(row[t])  # what the grid stores, so that the sums match it exactly
        sumsq[t] += w * w


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def nearest_index(X: np.ndarray, n: int, x: np.ndarray, inv_ls: np.ndarray) -> int:  # pragma: no cover
    """The row of X[:n] closest to x in the scaled distance.

    For a stationary kernel that decreases with distance (the squared exponential and every Matérn) this is
    the row with the largest k(x_i, x).
    """
    best = 0
    best_d = np.inf
    for i in range(n):
        d2 = 0.0
        for c in range(x.size):
            t = (X[i, c] - x[c]) * inv_ls[c]
            d2 += t * t
        if d2 < best_d:
            best_d = d2
            best = i
    return best


@njit(cache=True, nogil=True, fastmath=FASTMATH, inline="always")
def _rotate_flush(
    src: np.ndarray, dst: np.ndarray, x: np.ndarray, c: float, s: float, tiny: float
) -> None:  # pragma: no cover - compiled
    # The Givens rotation (c, s) of src against x, into dst and x; entries below tiny in magnitude become 0.
    # dst may be src shifted by one row and column in the same buffer: they never overlap element-wise.
    for t in range(x.size):
        a = src[t]
        b = c * a + s * x[t]
        v = c * x[t] - s * a
        dst[t] = b if abs(b) >= tiny else 0.0
        x[t] = v if abs(v) >= tiny else 0.0


@njit(cache=True, nogil=True)
def cholesky_delete(U: np.ndarray, n: int, i: int) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """Remove row and column i from the factor, given U = Lᵀ of L[:n, :n]; in place, the result fills n − 1.

    Returns:
        The cosines and sines ``(m,)`` of the m = n − 1 − i Givens rotations that were applied, in order.
    """
    m = n - 1 - i
    # Columns of L left of i (rows of U above i) lose their entry i: shift their tails left by one.
    for r in range(i):
        row = U[r]
        for c in range(i, n - 1):
            row[c] = row[c + 1]
        row[n - 1] = 0.0
    x = U[i, i + 1 : n].copy()  # l32, the deleted point's column below the diagonal
    cc = np.empty(m)
    ss = np.empty(m)
    # Column k of L33 moves one place up and left and absorbs x through the k-th rotation; x carries
    # what is left of l32 to the columns after it. One streaming pass over each column.
    for k in range(m):
        src = U[i + 1 + k]
        dst = U[i + k]
        a = src[i + 1 + k]
        norm = math.hypot(a, x[k])
        c = a / norm
        s = x[k] / norm
        cc[k] = c
        ss[k] = s
        dst[i + k] = norm
        _rotate_flush(src[i + 2 + k : n], dst[i + 1 + k : n - 1], x[k + 1 : m], c, s, UNDERFLOW)
        dst[n - 1] = 0.0
    for c in range(n):
        U[n - 1, c] = 0.0
    return cc, ss


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def rotate_rows(
    V: np.ndarray, n: int, i: int, cc: np.ndarray, ss: np.ndarray, tiny: float = 0.0
) -> None:  # pragma: no cover - compiled
    """Carry a deletion of point i over to W = L⁻¹B stored in V[:n]: the result fills V[:n-1], in place.

    The row that the rotations push out (what the deleted point contributed) is left in V[n-1]. Each row
    moves up by one and takes its rotation in the same pass, so V is read and written once. Entries below
    ``tiny`` in magnitude become 0: in float32, values under 1.2e-38 are subnormal, which the squared
    exponential's far tails produce, and every operation on them is about a hundred times slower.
    """
    m = n - 1 - i
    v = V[i].copy()
    for kk in range(m):
        _rotate_flush(V[i + kk + 1], V[i + kk], v, cc[kk], ss[kk], tiny)
    V[n - 1] = v


@njit(cache=True, nogil=True)
def rotate_vector(w: np.ndarray, n: int, i: int, cc: np.ndarray, ss: np.ndarray) -> None:  # pragma: no cover
    """The same as ``rotate_rows`` for a vector w = L⁻¹b stored in w[:n]; the pushed-out entry is left in w[n-1]."""
    m = n - 1 - i
    v = w[i]
    for r in range(i, n - 1):
        w[r] = w[r + 1]
    for kk in range(m):
        a = w[i + kk]
        w[i + kk] = cc[kk] * a + ss[kk] * v
        v = cc[kk] * v - ss[kk] * a
    w[n - 1] = v


_LINKED = False


def link() -> None:
    """Load the compiled routines that others call before those callers, once per process.

    ``point_solve`` calls ``kernel_solve``, which calls ``kernel_row`` and ``forward_solve``. Loaded from numba's
    cache, a caller runs with the callees already loaded in the process if there are any, and with copies of its
    own if not, and the two differ in the last bits (``fastmath`` lets the compiler reorder sums): measured, a
    process whose first call was ``point_solve`` predicted other bits than a process that compiled the routines
    afresh or loaded ``forward_solve`` first, so the same seed gave another session at rounding level. Loaded
    callees first, every process computes the bits a fresh compilation computes.
    """
    global _LINKED
    if _LINKED:
        return
    U, X, v, inv_ls = np.ones((1, 1)), np.zeros((1, 1)), np.zeros(1), np.ones(1)
    forward_solve(U, 1, v)
    kernel_row(X, v, inv_ls, 0, 1.0, np.empty(1))
    kernel_solve(U, X, 1, v, inv_ls, 0, 1.0)
    point_solve(U, X, v, 1, v, inv_ls, 0, 1.0)
    _LINKED = True
