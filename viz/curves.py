"""Learning curves of a sweep or a study as a Rerun recording: per cell, the mean over seeds and a ±1 sd band.

Each plot has one legend entry per cell, named by what tells it apart from the plot's other cells (the plot's
title says the rest: "gpc, e=0.2" rather than "pendulum, gpc, e=0.2, γ=0.05"); the band's two edges are drawn
in the same colour, fainter, and unnamed (the viewer lists all unnamed series as one blank entry). A learner
keeps its colour family in every plot (Tableau's ten: blue, orange, green, …), and its variants in one plot
(error rates, say) are shades of it, lighter as they go; the legend sits in the corner the curves leave most
free. A study with a few environments (or γ) gets one tab with a row of plots each; one with more gets a tab
each, so that no plot is tiny and no pane is empty. Values are kept at four decimals. With ``smooth=3`` each
seed's curve is a walking mean of 3 before the mean over seeds, as the paper plots (Sec. V).

The recording says what made it (``viz.inspect.CURVES_PROPERTY``: "the curves of `gpc reproduce`", or of
`gpc study report`) and with which rerun-sdk and gpc, for ``gpc inspect``.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np

from gpc.stats import walking_mean

__all__ = ["legend_corner", "write_curves"]

# (key, title, what the x axis counts)
_QUANTITIES = (("return", "return", "episode"), ("normalised_learning_rate", "learning rate (normalised)", "episode"),
               ("feedback_rate", "feedback rate", "episode"), ("corrections", "corrections", "episode"),
               ("instance_rate", "learning rate per feedback instance (normalised, Fig. 6)", "instance"))
# Tableau's ten colours: distinct, and kind to the colour-blind in their first six.
_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
_ROW = 3
"""The most plots side by side."""
_ONE_TAB = 3
"""A study with at most this many environments (or environment and γ) gets a single tab."""
_CORNERS = ("RightBottom", "LeftTop", "RightTop", "LeftBottom")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_")


def _values(cell, key: str, smooth: int) -> np.ndarray:
    values = cell.instance_rates() if key == "instance_rate" else cell.curve(key)
    return walking_mean(values, smooth) if smooth > 1 and values.size else values


def _distinct_names(labels: list[str], fallback: list[str]) -> list[str]:
    """Each label without the comma-separated parts that every label of the plot shares."""
    parts = [[p.strip() for p in label.split(",")] for label in labels]
    shared = set.intersection(*(set(p) for p in parts)) if parts else set()
    names = [", ".join(p for p in ps if p not in shared) for ps in parts]
    return [name or other for name, other in zip(names, fallback, strict=True)]


def _shade(color: tuple[int, int, int], k: int, n: int) -> tuple[int, int, int]:
    """The k-th of n shades of a colour: the colour itself, then lighter towards white (at most 60 %)."""
    mix = 0.6 * k / max(n - 1, 1) if n > 1 else 0.0
    return tuple(int(round(c + (255 - c) * mix)) for c in color)  # type: ignore[return-value]


def legend_corner(series: list[np.ndarray], entries: int) -> str:
    """The corner of a plot that the curves leave most free, for its legend.

    Args:
        series: each curve's values ``(T,)`` (NaN where it has none), on a shared x axis of episodes.
        entries: how many lines the legend has.

    Returns:
        One of Rerun's corners ("RightBottom", "LeftTop", "RightTop", "LeftBottom"), the first of the freest.
    """
    points = []
    for values in series:
        values = np.asarray(values, dtype=np.float64)
        if values.size < 2:
            continue
        x = np.linspace(0.0, 1.0, values.size * 4)  # along the lines, not only at the points
        y = np.interp(x, np.linspace(0.0, 1.0, values.size), values)
        points.append(np.column_stack([x, y])[np.isfinite(y)])
    if not points:
        return _CORNERS[0]
    xy = np.concatenate(points)
    low, high = xy[:, 1].min(), xy[:, 1].max()
    flat = high - low <= 1e-9 * max(1.0, abs(high))  # constant curves (up to rounding): drawn mid-height
    xy[:, 1] = 0.5 if flat else (xy[:, 1] - low) / (high - low)
    width, height = 0.45, min(0.9, 0.09 * (entries + 1))  # a legend's share of a plot, about
    boxes = {"RightBottom": (1 - width, 1, 0, height), "LeftTop": (0, width, 1 - height, 1),
             "RightTop": (1 - width, 1, 1 - height, 1), "LeftBottom": (0, width, 0, height)}
    inside = {corner: int(np.sum((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)))
              for corner, (x0, x1, y0, y1) in boxes.items()}
    return min(_CORNERS, key=lambda corner: inside[corner])


def _rows(views: list) -> list[list]:
    """Views in rows of at most ``_ROW``, as even as they go (4 → 2 + 2, 5 → 3 + 2)."""
    count = -(-len(views) // _ROW)
    size = -(-len(views) // count) if count else 0
    return [views[i:i + size] for i in range(0, len(views), size)] if size else []


def _page(rows: list[list], name: str):
    import rerun.blueprint as rrb

    return rrb.Vertical(*(rrb.Horizontal(*row) for row in rows), name=name)


def write_curves(path: Path, cells: list, quantities: tuple[str, ...] | None = None, bands: bool = True,
                 smooth: int = 3, title: str | None = None) -> Path:
    """Write ``curves.rrd``: ``curves/<study>/<env>[/gamma=γ]/<quantity>/{mean,band}/<cell>[/upper|/lower]``.

    Args:
        path: where to write.
        cells: ``gpc.app.experiments.Cell`` objects (or a study's cells: ``study``, ``env``, ``learner``,
            ``label``, ``curve(key)``).
        quantities: which per-episode quantities to plot (default all; "instance_rate" only for the
            learning-rate study).
        bands: draw the ±1 sd (ddof = 1) band.
        smooth: the walking mean's window applied per seed before the mean (1: off; the paper plots 3).
        title: what the recording is, for ``gpc inspect`` (default: the curves of `gpc study report` for a
            human-teacher study's cells, else of `gpc reproduce`).
    """
    import rerun as rr  # here: importing this module must not load Rerun
    import rerun.blueprint as rrb

    import gpc
    from viz.inspect import CURVES_PROPERTY
    from viz.stream import memory_stream, write_whole

    study_report = bool(cells) and all(getattr(c, "study", "") == "human study" for c in cells)
    title = title or ("the curves of `gpc study report`" if study_report else "the curves of `gpc reproduce`")
    keys = [k for k, _, _ in _QUANTITIES if quantities is None or k in quantities]
    groups: dict[tuple[str, str, str], list] = {}
    for cell in cells:
        where = f"{cell.env}/gamma={cell.feedback_rate:g}" if cell.study == "robustness" else cell.env
        for key in keys:
            if key == "instance_rate" and cell.study != "learning-rate":
                continue
            groups.setdefault((cell.study, where, key), []).append(cell)
    titles = {k: (t, x) for k, t, x in _QUANTITIES}
    families: dict[str, int] = {}  # learner → its colour family, in order of appearance
    for cell in cells:
        families.setdefault(str(getattr(cell, "learner", cell.label)), len(families))
    plotted: dict[tuple[str, str, str], list[tuple[str, list[np.ndarray], tuple, list]]] = {}
    for group, members in groups.items():
        study, where, key = group
        names = _distinct_names([m.label for m in members], [str(getattr(m, "learner", m.label)) for m in members])
        variants: dict[str, int] = {}
        for m in members:
            family = str(getattr(m, "learner", m.label))
            variants[family] = variants.get(family, 0) + 1
        seen: dict[str, int] = {}
        rows = []
        for cell, name in zip(members, names, strict=True):
            values = _values(cell, key, smooth)
            if values.size == 0 or not np.isfinite(values).any():
                continue
            family = str(getattr(cell, "learner", cell.label))
            color = _shade(_COLORS[families[family] % len(_COLORS)], seen.get(family, 0), variants[family])
            seen[family] = seen.get(family, 0) + 1
            count = np.isfinite(values).sum(axis=0)
            with warnings.catch_warnings():  # instances only one seed reached: no sd there (drawn as 0)
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(values, axis=0)
                sd = np.where(count > 1, np.nanstd(values, axis=0, ddof=1), 0.0)
            lines = [mean] + ([mean + sd, mean - sd] if bands else [])
            rows.append((name, lines, color, [cell.label]))
        if rows:
            plotted[group] = rows
    views: dict[str, dict[str, list]] = {}
    for (study, where, key), rows in plotted.items():
        origin = f"curves/{_slug(study)}/{where}/{key}"
        corner = legend_corner([line for _, lines, _, _ in rows for line in lines], len(rows))
        # The means carry the legend; the band lives beside them and is drawn, but not listed.
        views.setdefault(study, {}).setdefault(where, []).append(rrb.TimeSeriesView(
            origin=origin, contents=[f"{origin}/mean/**", f"{origin}/band/**"],
            name=f"{study} · {where.replace('/', ' · ').replace('gamma', 'γ')} · {titles[key][0]}",
            time_ranges=None, plot_legend=rrb.PlotLegend(corner=corner, visible=True)))
    tabs = []
    for study, by_where in views.items():
        if all(len(v) == 1 for v in by_where.values()):
            tabs.append(_page(_rows([v[0] for v in by_where.values()]), study))
        elif len(by_where) <= _ONE_TAB:
            tabs.append(_page([row for v in by_where.values() for row in _rows(v)], study))
        else:
            tabs.extend(_page(_rows(v), f"{study} · {where.replace('/', ' · ').replace('gamma', 'γ')}")
                        for where, v in by_where.items())
    blueprint = rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(state="collapsed"),
                              rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))
    # Made in memory and written whole at the end (a full disk: an OSError, not a file cut short).
    rec, memory = memory_stream("gpc-study" if study_report else "gpc-reproduce", blueprint)
    rec.send_property(CURVES_PROPERTY, rr.AnyValues(header=json.dumps({
        "format": "gpc-curves", "title": title, "rerun_version": rr.__version__, "gpc_version": gpc.__version__})))
    for (study, where, key), rows in plotted.items():
        timeline = titles[key][1]
        origin = f"curves/{_slug(study)}/{where}/{key}"
        for name, lines, color, (label,) in rows:
            entity = _slug(label)
            rec.log(f"{origin}/mean/{entity}", rr.SeriesLines(colors=[color], names=[name], widths=[2.5]),
                    static=True)
            series = [(f"{origin}/mean/{entity}", lines[0])]
            for edge, values in zip(("upper", "lower"), lines[1:], strict=False):
                # Rerun lists a series in the legend by its name: the edges get none of their own, so the
                # legend has one entry per cell.
                rec.log(f"{origin}/band/{entity}/{edge}", rr.SeriesLines(colors=[(*color, 70)], names=[""], widths=[1]),
                        static=True)
                series.append((f"{origin}/band/{entity}/{edge}", values))
            index = np.arange(lines[0].size)
            for path_, values in series:
                ok = np.isfinite(values)
                if ok.any():
                    rec.send_columns(path_, indexes=[rr.TimeColumn(timeline, sequence=index[ok])],
                                     columns=rr.Scalars.columns(scalars=np.round(values[ok], 4)))
    return write_whole(rec, memory, path)
