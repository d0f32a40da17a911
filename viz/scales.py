"""Colour scales of the maps: what each colour means, in numbers, and a stretch that shows small drops.

A GP's σ sits at its prior almost everywhere a short length-scale has seen no correction, so on a linear
scale from 0 to the prior σ nearly the whole map is one colour and the drop near a correction is a thin
ring. The σ and learning-rate maps therefore show ``v = d^(1/3)`` of the relative drop ``d`` below the
prior (or below r_max): half the colour range covers the top eighth of the values (d ≤ 1/8), so a σ 5 %
below the prior is already a third of the way along. Each map's bar is labelled with the values
themselves at the positions the stretch puts them, and says that it is stretched.

A map that holds only a sliver of its full range (σ at its prior almost everywhere, a correction far off the
slice) would still be one colour. ``Scale.fit`` then narrows the range to the values the map holds, rounded to
nice numbers, so that its colours span at least half the bar; the bar's labels follow each map state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Scale", "scale_for"]

_STRETCH = 1.0 / 3.0
# Where a stretched bar is labelled, as fractions of the value range from its bottom: evenly spaced values at
# unevenly spaced heights (0, 0.21, 0.5 and 1 of the bar) show the stretch at a glance.
_STRETCHED_TICKS = (0.0, 0.5, 0.875, 1.0)
_FILL = 0.5
"""The least share of the colour bar a map's values must span before ``Scale.fit`` narrows the range."""


@dataclass(frozen=True)
class Scale:
    """How one map's values become colours.

    Attributes:
        low: the value at the bottom of the bar.
        high: the value at the top of the bar.
        colormap: Rerun's colour map name.
        stretched: values are shown as the cube root of their relative drop from ``high`` (see the module).
        unit: a short name of the quantity, for the bar's title.
    """

    low: float
    high: float
    colormap: str
    stretched: bool = False
    unit: str = ""

    def display(self, values: np.ndarray) -> np.ndarray:
        """The image to log: the values themselves, or their stretched position in [0, 1] (1: the top)."""
        values = np.asarray(values, dtype=np.float32)
        if not self.stretched:
            return values
        span = self.high - self.low
        drop = np.clip((self.high - values) / span, 0.0, 1.0) if span > 0 else np.zeros_like(values)
        return (1.0 - drop ** _STRETCH).astype(np.float32)

    @property
    def depth_range(self) -> tuple[float, float]:
        """The range the colour map spans, in the logged image's units."""
        return (0.0, 1.0) if self.stretched else (self.low, self.high)

    def ticks(self) -> list[tuple[float, float]]:
        """(value, position along the bar from the bottom, 0…1) for the bar's labels."""
        if not self.stretched:
            return [(self.low, 0.0), ((self.low + self.high) / 2, 0.5), (self.high, 1.0)]
        span = self.high - self.low
        return [(self.low + f * span, float(self.display(np.array([self.low + f * span]))[0]))
                for f in _STRETCHED_TICKS]

    @property
    def caption(self) -> str:
        """What the bar says about itself beside its labels ('' for a linear bar)."""
        return "cube-root scale" if self.stretched else ""

    def fit(self, values: np.ndarray) -> Scale:
        """This scale, or one narrowed to ``values`` if on this one they would span less than half the bar.

        The narrowed range is [min, max] of the finite values rounded outwards to two significant digits of
        their spread, within this scale's range. A map that is flat to within a thousandth of the range keeps
        this scale: it is one colour because it holds one value.
        """
        values = np.asarray(values, dtype=np.float64)
        values = values[np.isfinite(values)]
        span = self.high - self.low
        if not values.size or span <= 0:
            return self
        lo, hi = float(values.min()), float(values.max())
        if hi - lo <= 1e-3 * span:
            return self
        shown = self.display(np.array([lo, hi]))
        if float(shown[1] - shown[0]) >= _FILL * float(self.depth_range[1] - self.depth_range[0]):
            return self
        step = 10.0 ** (np.floor(np.log10(hi - lo)) - 1)
        low = max(self.low, float(np.floor(lo / step) * step))
        high = min(self.high, float(np.ceil(hi / step) * step))
        return Scale(low, high, self.colormap, stretched=self.stretched, unit=self.unit)

    def gradient(self, rows: int, cols: int = 3) -> np.ndarray:
        """A ``(rows, cols)`` strip from the top of the bar (row 0) to its bottom, in the image's units."""
        top, bottom = (1.0, 0.0) if self.stretched else (self.high, self.low)
        column = np.linspace(top, bottom, rows, dtype=np.float32)
        return np.repeat(column[:, None], cols, axis=1)


def scale_for(kind: str, low: float, high: float) -> Scale:
    """The scale of one kind of map (see ``viz.blueprint.MAP_KINDS``) over [low, high]."""
    if kind == "policy":
        return Scale(low, high, "CyanToYellow", unit="action")
    if kind == "learning_rate":
        return Scale(low, high, "Inferno", stretched=high > low, unit="r")
    return Scale(low, high, "Viridis", stretched=True, unit="σ")
