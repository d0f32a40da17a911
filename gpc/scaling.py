"""Input scaling for the GPs' length-scales (paper, Sec. III-B).

A kernel with length-scale l on inputs scaled by M = diag(w)⁻² is the same as a kernel with per-dimension
length-scales l·w_i on the raw inputs, which is how the scaling is applied here.

- GPC-CS (``CustomScaling``): w are fixed weights chosen by the user, one per input dimension.
- GPC-NS (``NormalizedScaling``): w are the running standard deviations of the inputs seen so far (Welford's
  algorithm), updated with every correction (Alg. 2, line 12), so that no per-task tuning is needed.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CustomScaling", "NormalizedScaling", "Scaling"]


class Scaling:
    """Per-dimension input weights w: the kernel's length-scales are l·w."""

    def weights(self) -> np.ndarray:
        """The current weights ``(d,)``."""
        raise NotImplementedError

    def observe(self, x: np.ndarray) -> None:
        """Take one more input into account (a no-op for fixed weights)."""

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that restore this object with ``from_state``."""
        raise NotImplementedError


class CustomScaling(Scaling):
    """Fixed weights (GPC-CS): M_cs = diag(w)⁻².

    Args:
        weights: one positive weight per input dimension: a dimension with a larger weight needs a larger
            change to count as "different", so the kernel is wider along it.
    """

    def __init__(self, weights: np.ndarray | tuple[float, ...]) -> None:
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.size == 0 or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(f"scaling weights must be positive numbers, got {weights!r}")
        self._w = w

    def weights(self) -> np.ndarray:
        """The fixed weights."""
        return self._w.copy()

    def state(self) -> dict[str, np.ndarray]:
        """The weights."""
        return {"weights": self._w.copy()}

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray]) -> CustomScaling:
        """Rebuild from ``state()``."""
        return cls(state["weights"])


class NormalizedScaling(Scaling):
    """Running standard deviations as weights (GPC-NS): M_ns = diag(σ_m)⁻².

    Args:
        dim: the input dimension.
        initial: the weights to use until two inputs have been seen (and the floor's reference).
        floor: the smallest weight, as a fraction of ``initial``, so that a dimension that has not varied
            yet (every input equal) does not make the kernel infinitely narrow.
    """

    def __init__(self, dim: int, initial: np.ndarray | float = 1.0, floor: float = 1e-2) -> None:
        self._initial = np.broadcast_to(np.asarray(initial, dtype=np.float64), (dim,)).copy()
        if np.any(self._initial <= 0):
            raise ValueError(f"initial weights must be positive, got {initial!r}")
        self._floor = float(floor)
        self.count = 0
        self._mean = np.zeros(dim)
        self._m2 = np.zeros(dim)

    def observe(self, x: np.ndarray) -> None:
        """Welford's update of the running mean and sum of squared deviations."""
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        self.count += 1
        delta = x - self._mean
        self._mean += delta / self.count
        self._m2 += delta * (x - self._mean)

    def weights(self) -> np.ndarray:
        """The running standard deviations (sample, ddof = 1), floored; ``initial`` before two inputs."""
        if self.count < 2:
            return self._initial.copy()
        std = np.sqrt(self._m2 / (self.count - 1))
        return np.maximum(std, self._floor * self._initial)

    def state(self) -> dict[str, np.ndarray]:
        """Count, mean, sum of squared deviations, initial weights and floor."""
        return {
            "count": np.array(self.count),
            "mean": self._mean.copy(),
            "m2": self._m2.copy(),
            "initial": self._initial.copy(),
            "floor": np.array(self._floor),
        }

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray]) -> NormalizedScaling:
        """Rebuild from ``state()``."""
        obj = cls(state["mean"].size, state["initial"], float(state["floor"]))
        obj.count = int(state["count"])
        obj._mean = np.array(state["mean"], dtype=np.float64)
        obj._m2 = np.array(state["m2"], dtype=np.float64)
        return obj
