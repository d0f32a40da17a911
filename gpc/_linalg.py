"""Compiled O(N²) Cholesky kernels for the online GP.

The factor ``L`` lives in the top-left ``n × n`` corner of a larger, row-major buffer (room to grow without
copying). These loops work on that corner in place; written with numba because a Python-level loop of
numpy calls over N columns costs about five times as much as the same loop compiled.

Deleting point i from K = L Lᵀ (Seeger, "Low rank updates for the Cholesky decomposition", 2004):
with L = [[L11, 0, 0], [l21ᵀ, l22, 0], [L31, l32, L33]], the factor without row and column i is
[[L11, 0], [L31, L33']] where L33' L33'ᵀ = L33 L33ᵀ + l32 l32ᵀ, a rank-one update done with Givens
rotations. The rotations are returned so that anything expressed as L⁻¹·B (the whitened targets, tracked
grids) can be carried along with the same O(N) work per row.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "KERNEL_CODES",
    "cholesky_delete",
    "forward_solve",
    "kernel_solve",
    "nearest_index",
    "rotate_rows",
    "rotate_vector",
]

# Kernels the fused single-point path knows: squared exponential and the closed-form Matérns.
KERNEL_CODES = {"se": 0, "matern0.5": 1, "matern1.5": 2, "matern2.5": 3}


@njit(cache=True, nogil=True, fastmath=True)
def forward_solve(L: np.ndarray, n: int, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Solve L[:n, :n] x = b[:n] for x by forward substitution (row-major: each row is contiguous)."""
    x = np.empty(n)
    for j in range(n):
        acc = b[j]
        row = L[j]
        for k in range(j):
            acc -= row[k] * x[k]
        x[j] = acc / row[j]
    return x


@njit(cache=True, nogil=True, fastmath=True)
def kernel_solve(
    L: np.ndarray, X: np.ndarray, n: int, x: np.ndarray, inv_ls: np.ndarray, code: int, variance: float
) -> np.ndarray:  # pragma: no cover - compiled
    """L[:n, :n]⁻¹ k(X[:n], x) in one pass: the kernel column (``code`` from KERNEL_CODES) and its solve.

    This is the whole cost of a single-point prediction; fusing it avoids a handful of numpy calls whose
    overhead is comparable to the O(N²) solve itself for N in the hundreds.
    """
    d = x.size
    k = np.empty(n)
    for i in range(n):
        r2 = 0.0
        for c in range(d):
            t = (X[i, c] - x[c]) * inv_ls[c]
            r2 += t * t
        if code == 0:
            k[i] = variance * math.exp(-0.5 * r2)
        else:
            r = math.sqrt(r2)
            if code == 1:
                k[i] = variance * math.exp(-r)
            elif code == 2:
                t = math.sqrt(3.0) * r
                k[i] = variance * (1.0 + t) * math.exp(-t)
            else:
                t = math.sqrt(5.0) * r
                k[i] = variance * (1.0 + t + t * t / 3.0) * math.exp(-t)
    return forward_solve(L, n, k)


@njit(cache=True, nogil=True, fastmath=True)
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


@njit(cache=True, nogil=True)
def cholesky_delete(L: np.ndarray, n: int, i: int) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """Remove row and column i from the factor in L[:n, :n], in place; the result fills L[:n-1, :n-1].

    Returns:
        The cosines and sines ``(m,)`` of the m = n − 1 − i Givens rotations that were applied, in order.
    """
    m = n - 1 - i
    x = np.empty(m)
    for r in range(m):
        x[r] = L[i + 1 + r, i]
    # Shift rows below i up by one and columns right of i left by one (lower triangle only).
    for r in range(i + 1, n):
        dst = L[r - 1]
        src = L[r]
        for k in range(i):
            dst[k] = src[k]
        for k in range(i, r):
            dst[k] = src[k + 1]
    for k in range(n):
        L[n - 1, k] = 0.0
    # Rank-one update of the trailing block, row by row: row j needs only the rotations of the rows above it.
    # Each row's rotations form a serial chain (through x_j); blocks of rows advance their chains together,
    # which keeps several independent chains in flight instead of waiting on one.
    cc = np.empty(m)
    ss = np.empty(m)
    block = 8
    for jb in range(0, m, block):
        je = min(jb + block, m)
        for kk in range(jb):
            c = cc[kk]
            s = ss[kk]
            col = i + kk
            for r in range(jb, je):
                row = L[i + r]
                a = row[col]
                row[col] = c * a + s * x[r]
                x[r] = c * x[r] - s * a
        for r in range(jb, je):
            row = L[i + r]
            for kk in range(jb, r):
                a = row[i + kk]
                row[i + kk] = cc[kk] * a + ss[kk] * x[r]
                x[r] = cc[kk] * x[r] - ss[kk] * a
            a = row[i + r]
            norm = math.hypot(a, x[r])
            cc[r] = a / norm
            ss[r] = x[r] / norm
            row[i + r] = norm
    return cc, ss


@njit(cache=True, nogil=True)
def rotate_rows(V: np.ndarray, n: int, i: int, cc: np.ndarray, ss: np.ndarray) -> None:  # pragma: no cover
    """Carry a deletion of point i over to W = L⁻¹B stored in V[:n]: the result fills V[:n-1], in place.

    The row that the rotations push out (what the deleted point contributed) is left in V[n-1].
    """
    m = n - 1 - i
    cols = V.shape[1]
    v = V[i].copy()
    for r in range(i, n - 1):
        V[r] = V[r + 1]
    for kk in range(m):
        row = V[i + kk]
        c = cc[kk]
        s = ss[kk]
        for t in range(cols):
            a = row[t]
            row[t] = c * a + s * v[t]
            v[t] = c * v[t] - s * a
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
