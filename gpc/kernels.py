"""Stationary covariance functions with a length-scale per input dimension (ARD).

Both kernels are small objects in the style of scikit-learn's ``kernels.py``: the constructor only stores
(and validates) its arguments, ``k(X, Y)`` returns the ``(n, m)`` covariance matrix and ``diag(X)`` its
diagonal ``(n,)``. Distances go through ``scipy.spatial.distance.cdist`` on inputs divided by their
length-scales, which is several times faster than broadcasting and builds no ``(n, m, d)`` temporaries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist
from scipy.special import gamma, kv

__all__ = ["UNDERFLOW", "Kernel", "Matern", "SquaredExponential"]

# Covariances below UNDERFLOW·σ² are returned as 0. They change no prediction (by less than 1e-150 of its
# scale), but multiplied together in a solve they underflow into subnormal floats, which cost about a
# hundred times a normal operation. A squared exponential gives them between inputs more than 26
# length-scales apart (r² > 690), as the Pendulum human model (length-scale 0.1, θ̇ spanning ±8) does;
# the README's results give what they cost.
UNDERFLOW = 1e-150


def _as_2d(X: np.ndarray) -> np.ndarray:
    """Inputs as ``(n, d)``; a 1-D array is one point."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 1:
        X = X[None, :]
    if X.ndim != 2:
        raise ValueError(f"expected inputs of shape (n, d), got an array of shape {X.shape}")
    return X


@dataclass(frozen=True)
class Kernel:
    """Base class: signal variance and per-dimension length-scales.

    Attributes:
        variance: the signal variance σ², the prior variance of f at any input.
        lengthscale: one length-scale per input dimension, or a scalar shared by all of them.
    """

    variance: float = 1.0
    lengthscale: float | tuple[float, ...] | np.ndarray = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.variance) and self.variance > 0):
            raise ValueError(f"kernel variance must be a positive number, got {self.variance!r}")
        ls = np.atleast_1d(np.asarray(self.lengthscale, dtype=np.float64))
        if ls.ndim != 1 or not np.all(np.isfinite(ls)) or np.any(ls <= 0):
            raise ValueError(f"kernel length-scales must be positive numbers, got {self.lengthscale!r}")
        object.__setattr__(self, "lengthscale", tuple(float(v) for v in ls))
        object.__setattr__(self, "_inv_ls", 1.0 / ls)  # cached: the hot path divides by it for every point

    @property
    def code(self) -> int:
        """The kernel's code for the compiled single-point path (``gpc._linalg.KERNEL_CODES``), or -1."""
        return -1

    @property
    def prior_std(self) -> float:
        """The prior standard deviation √σ², the largest σ a posterior can have."""
        return math.sqrt(self.variance)

    def scaled_distance(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Euclidean distance between rows of X and Y after dividing each dimension by its length-scale."""
        ls = np.asarray(self.lengthscale)
        X, Y = _as_2d(X), _as_2d(Y)
        if ls.size not in (1, X.shape[1]) or X.shape[1] != Y.shape[1]:
            raise ValueError(
                f"inputs of dimension {X.shape[1]} and {Y.shape[1]} do not match the kernel's "
                f"{ls.size} length-scales"
            )
        return cdist(X / ls, Y / ls)

    def of_distance(self, r: np.ndarray) -> np.ndarray:
        """The covariance as a function of the scaled distance r ≥ 0."""
        raise NotImplementedError

    def __call__(self, X: np.ndarray, Y: np.ndarray | None = None) -> np.ndarray:
        """Covariance matrix between the rows of X ``(n, d)`` and Y ``(m, d)``: ``(n, m)``."""
        cov = self.of_distance(self.scaled_distance(X, X if Y is None else Y))
        cov[cov < UNDERFLOW * self.variance] = 0.0
        return cov

    def diag(self, X: np.ndarray) -> np.ndarray:
        """k(x, x) for each row of X: ``(n,)``, the signal variance for a stationary kernel."""
        return np.full(_as_2d(X).shape[0], self.variance)

    def with_lengthscale(self, lengthscale: float | tuple[float, ...] | np.ndarray) -> Kernel:
        """The same kernel with other length-scales (used when input scaling changes)."""
        fields = {k: getattr(self, k) for k in self.__dataclass_fields__}
        fields["lengthscale"] = lengthscale
        return type(self)(**fields)


@dataclass(frozen=True)
class SquaredExponential(Kernel):
    """Squared-exponential kernel, the paper's eq. (4) with ARD (Rasmussen & Williams eq. 4.9).

    k(x, x') = σ² · exp(−½ r²),  r² = Σ_i (x_i − x'_i)² / l_i².
    """

    @property
    def code(self) -> int:
        """The compiled path's code for this kernel."""
        return 0

    def of_distance(self, r: np.ndarray) -> np.ndarray:
        """σ² exp(−r²/2)."""
        return self.variance * np.exp(-0.5 * np.square(r))


@dataclass(frozen=True)
class Matern(Kernel):
    """Matérn kernel with ARD (Rasmussen & Williams eq. 4.14).

    k(r) = σ² · 2^(1−ν)/Γ(ν) · (√(2ν) r)^ν · K_ν(√(2ν) r),  r = |(x − x') / l|,

    with K_ν the modified Bessel function of the second kind. The paper's eq. (5) prints the factor
    inside the power as √(2ν)·2/l; the standard form (used here) has √(2ν)·r/l, so that k(0) = σ².
    ν = 1/2, 3/2 and 5/2 use their closed forms; any other ν > 0 goes through ``scipy.special.kv``.

    Attributes:
        nu: the smoothness ν > 0.
    """

    nu: float = 1.5

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (np.isfinite(self.nu) and self.nu > 0):
            raise ValueError(f"Matérn smoothness nu must be a positive number, got {self.nu!r}")

    @property
    def code(self) -> int:
        """The compiled path's code for ν = ½, 3⁄2, 5⁄2; -1 for any other ν."""
        return {0.5: 1, 1.5: 2, 2.5: 3}.get(self.nu, -1)

    def of_distance(self, r: np.ndarray) -> np.ndarray:
        """The Matérn covariance of the scaled distance."""
        nu = self.nu
        if nu == 0.5:
            return self.variance * np.exp(-r)
        if nu == 1.5:
            t = math.sqrt(3.0) * r
            return self.variance * (1.0 + t) * np.exp(-t)
        if nu == 2.5:
            t = math.sqrt(5.0) * r
            return self.variance * (1.0 + t + np.square(t) / 3.0) * np.exp(-t)
        t = np.sqrt(2.0 * nu) * np.asarray(r, dtype=np.float64)
        out = np.full_like(t, self.variance)
        pos = t > 0
        tp = t[pos]
        with np.errstate(over="ignore", invalid="ignore"):
            vals = self.variance * (2.0 ** (1.0 - nu) / gamma(nu)) * tp**nu * kv(nu, tp)
        # K_ν underflows to 0 far away and (t^ν · K_ν) → 2^(ν−1)Γ(ν) as t → 0: both limits are exact.
        vals = np.where(np.isfinite(vals), vals, 0.0)
        out[pos] = np.minimum(vals, self.variance)
        return out
