"""Small statistics every report shares: the paper's walking mean and the sample standard deviation.

The paper plots its curves after "a walking mean of 3 samples" (Sec. V); a spread over seeds, participants or
evaluation episodes is the sample standard deviation (ddof = 1), undefined for fewer than two values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["sample_sd", "walking_mean"]


def walking_mean(values: np.ndarray, window: int = 3) -> np.ndarray:
    """The trailing walking mean over the last axis, NaN-aware.

    The paper plots its results so (Sec. V: "a walking mean of 3 samples"); the first ``window − 1`` points
    average what there is.
    """
    values = np.asarray(values, dtype=np.float64)
    if window <= 1 or values.shape[-1] == 0:
        return values
    out = np.empty_like(values)
    for t in range(values.shape[-1]):
        chunk = values[..., max(0, t - window + 1):t + 1]
        finite = np.isfinite(chunk)
        count = finite.sum(axis=-1)
        total = np.where(finite, chunk, 0.0).sum(axis=-1)
        out[..., t] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return out


def sample_sd(values: Sequence[float] | np.ndarray) -> float:
    """The sample standard deviation (ddof = 1) of ``values``; NaN for fewer than two."""
    values = np.asarray(values, dtype=np.float64).ravel()
    return float(values.std(ddof=1)) if values.size > 1 else math.nan
