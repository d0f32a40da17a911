"""Learning curves of a sweep as a Rerun recording: per cell, the mean over seeds and a ±1 sd band.

Each plot has one legend entry per cell: the mean line carries the cell's name; the band's two edges are drawn
in the same colour, fainter, and unnamed (the viewer lists all unnamed series as one blank entry). Colours
follow the cell's place in its plot (Tableau's ten), one blueprint tab per study, values at four decimals.
With ``smooth=3`` each seed's curve is a walking mean of 3 before the mean over seeds, as the paper plots
(Sec. V).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from gpc.stats import walking_mean

__all__ = ["write_curves"]

# (key, title, what the x axis counts)
_QUANTITIES = (("return", "return", "episode"), ("normalised_learning_rate", "learning rate (normalised)", "episode"),
               ("feedback_rate", "feedback rate", "episode"), ("corrections", "corrections", "episode"),
               ("instance_rate", "learning rate per feedback instance (normalised, Fig. 6)", "instance"))
# Tableau's ten colours: distinct, and kind to the colour-blind in their first six.
_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_")


def _values(cell, key: str, smooth: int) -> np.ndarray:
    values = cell.instance_rates() if key == "instance_rate" else cell.curve(key)
    return walking_mean(values, smooth) if smooth > 1 and values.size else values


def write_curves(path: Path, cells: list, quantities: tuple[str, ...] | None = None, bands: bool = True,
                 smooth: int = 3) -> Path:
    """Write ``curves.rrd``: ``curves/<study>/<env>[/gamma=γ]/<quantity>/{mean,band}/<cell>[/upper|/lower]``.

    Args:
        path: where to write.
        cells: ``gpc.app.experiments.Cell`` objects.
        quantities: which per-episode quantities to plot (default all; "instance_rate" only for the
            learning-rate study).
        bands: draw the ±1 sd (ddof = 1) band.
        smooth: the walking mean's window applied per seed before the mean (1: off; the paper plots 3).
    """
    import rerun as rr  # here: importing this module must not load Rerun
    import rerun.blueprint as rrb

    rec = rr.RecordingStream("gpc-reproduce")
    keys = [k for k, _, _ in _QUANTITIES if quantities is None or k in quantities]
    groups: dict[tuple[str, str, str], list] = {}
    for cell in cells:
        where = f"{cell.env}/gamma={cell.feedback_rate:g}" if cell.study == "robustness" else cell.env
        for key in keys:
            if key == "instance_rate" and cell.study != "learning-rate":
                continue
            groups.setdefault((cell.study, where, key), []).append(cell)
    titles = {k: (t, x) for k, t, x in _QUANTITIES}
    views: dict[str, list] = {}
    for study, where, key in groups:
        origin = f"curves/{_slug(study)}/{where}/{key}"
        # The means carry the legend; the band lives beside them and is drawn, but not listed.
        views.setdefault(study, []).append(rrb.TimeSeriesView(
            origin=origin, contents=[f"{origin}/mean/**", f"{origin}/band/**"],
            name=f"{study} · {where.replace('/', ' · ').replace('gamma', 'γ')} · {titles[key][0]}",
            time_ranges=None, plot_legend=rrb.PlotLegend(corner="RightBottom", visible=True)))
    tabs = [rrb.Grid(*study_views, grid_columns=min(len(study_views), 3), name=study)
            for study, study_views in views.items()]
    blueprint = rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(state="collapsed"),
                              rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))
    rec.save(str(path), default_blueprint=blueprint)
    for (study, where, key), members in groups.items():
        timeline = titles[key][1]
        for i, cell in enumerate(members):
            values = _values(cell, key, smooth)
            if values.size == 0 or not np.isfinite(values).any():
                continue
            count = np.isfinite(values).sum(axis=0)
            with warnings.catch_warnings():  # instances only one seed reached: no sd there (drawn as 0)
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(values, axis=0)
                sd = np.where(count > 1, np.nanstd(values, axis=0, ddof=1), 0.0)
            origin = f"curves/{_slug(study)}/{where}/{key}"
            name = _slug(cell.label)
            color = _COLORS[i % len(_COLORS)]
            rec.log(f"{origin}/mean/{name}", rr.SeriesLines(colors=[color], names=[cell.label], widths=[2.5]),
                    static=True)
            lines = [(f"{origin}/mean/{name}", mean)]
            if bands:
                faint = (*color, 70)
                for edge, series in (("upper", mean + sd), ("lower", mean - sd)):
                    # Rerun lists a series in the legend by its name: the edges get none of their own, so the
                    # legend has one entry per cell.
                    rec.log(f"{origin}/band/{name}/{edge}", rr.SeriesLines(colors=[faint], names=[""], widths=[1]),
                            static=True)
                    lines.append((f"{origin}/band/{name}/{edge}", series))
            index = np.arange(mean.size)
            for entity, series in lines:
                ok = np.isfinite(series)
                if ok.any():
                    rec.send_columns(entity, indexes=[rr.TimeColumn(timeline, sequence=index[ok])],
                                     columns=rr.Scalars.columns(scalars=np.round(series[ok], 4)))
    rec.flush()
    rec.disconnect()
    return path
