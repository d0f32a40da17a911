"""Learning curves of a sweep as a Rerun recording: per cell, the mean over seeds and a ±1 sd band."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

__all__ = ["write_curves"]

_QUANTITIES = (("return", "return"), ("normalised_learning_rate", "learning rate (normalised)"),
               ("feedback_rate", "feedback rate"), ("corrections", "corrections"))
_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_")


def write_curves(path: Path, cells: list, quantities: tuple[str, ...] | None = None, bands: bool = True) -> Path:
    """Write ``curves.rrd``: ``curves/<study>/<env>[/gamma=γ]/<quantity>/<cell>/{mean,upper,lower}`` by episode."""
    rec = rr.RecordingStream("gpc-reproduce")
    # One plot per (study, env, feedback rate, quantity): a handful of cells each, so the lines stay legible.
    keys = [k for k, _ in _QUANTITIES if quantities is None or k in quantities]
    groups: dict[tuple[str, str, str], list] = {}
    for cell in cells:
        where = f"{cell.env}/gamma={cell.feedback_rate:g}" if cell.study == "robustness" else cell.env
        for key in keys:
            groups.setdefault((cell.study, where, key), []).append(cell)
    views: dict[str, list] = {}
    for study, where, key in groups:
        views.setdefault(study, []).append(rrb.TimeSeriesView(
            origin=f"curves/{_slug(study)}/{where}/{key}",
            name=f"{study} · {where.replace('/', ' · ').replace('gamma', 'γ')} · {dict(_QUANTITIES)[key]}"))
    tabs = [rrb.Grid(*study_views, grid_columns=len(keys), name=study) for study, study_views in views.items()]
    blueprint = rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="episode", state="collapsed"),
                              rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))
    rec.save(str(path), default_blueprint=blueprint)
    for (study, where, key), members in groups.items():
        for i, cell in enumerate(members):
            values = cell.curve(key)
            if values.size == 0 or not np.isfinite(values).any():
                continue
            mean = np.nanmean(values, axis=0)
            sd = np.nanstd(values, axis=0)
            base = f"curves/{_slug(study)}/{where}/{key}/{_slug(cell.label)}"
            color = _COLORS[i % len(_COLORS)]
            faint = (*color, 90)
            rec.log(f"{base}/mean", rr.SeriesLines(colors=[color], names=[f"{cell.label}"], widths=[2]), static=True)
            lines = [("mean", mean)]
            if bands:
                rec.log(f"{base}/upper", rr.SeriesLines(colors=[faint], names=[f"{cell.label} +1 sd"], widths=[1]),
                        static=True)
                rec.log(f"{base}/lower", rr.SeriesLines(colors=[faint], names=[f"{cell.label} −1 sd"], widths=[1]),
                        static=True)
                lines += [("upper", mean + sd), ("lower", mean - sd)]
            episodes = np.arange(mean.size)
            for name, series in lines:
                ok = np.isfinite(series)
                if ok.any():
                    rec.send_columns(f"{base}/{name}", indexes=[rr.TimeColumn("episode", sequence=episodes[ok])],
                                     columns=rr.Scalars.columns(scalars=series[ok]))
    rec.flush()
    rec.disconnect()
    return path
