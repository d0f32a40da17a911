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


def write_curves(path: Path, cells: list) -> Path:
    """Write ``curves.rrd``: ``curves/<study>/<env>/<quantity>/<cell>/{mean,upper,lower}`` over episodes."""
    rec = rr.RecordingStream("gpc-reproduce")
    groups: dict[tuple[str, str, str], list] = {}
    for cell in cells:
        for key, _ in _QUANTITIES:
            groups.setdefault((cell.study, cell.env, key), []).append(cell)
    views: dict[str, list] = {}
    for study, env, key in groups:
        views.setdefault(study, []).append(rrb.TimeSeriesView(
            origin=f"curves/{_slug(study)}/{env}/{key}", name=f"{study} · {env} · {dict(_QUANTITIES)[key]}"))
    tabs = [rrb.Grid(*study_views, grid_columns=len(_QUANTITIES), name=study) for study, study_views in views.items()]
    blueprint = rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="episode", state="collapsed"))
    rec.save(str(path), default_blueprint=blueprint)
    for (study, env, key), members in groups.items():
        for i, cell in enumerate(members):
            values = cell.curve(key)
            if values.size == 0:
                continue
            mean = np.nanmean(values, axis=0)
            sd = np.nanstd(values, axis=0)
            base = f"curves/{_slug(study)}/{env}/{key}/{_slug(cell.label)}"
            color = _COLORS[i % len(_COLORS)]
            faint = (*color, 90)
            rec.log(f"{base}/mean", rr.SeriesLines(colors=[color], names=[f"{cell.label}"], widths=[2]), static=True)
            rec.log(f"{base}/upper", rr.SeriesLines(colors=[faint], names=[f"{cell.label} +1 sd"], widths=[1]),
                    static=True)
            rec.log(f"{base}/lower", rr.SeriesLines(colors=[faint], names=[f"{cell.label} −1 sd"], widths=[1]),
                    static=True)
            episodes = np.arange(mean.size)
            for name, series in (("mean", mean), ("upper", mean + sd), ("lower", mean - sd)):
                ok = np.isfinite(series)
                if ok.any():
                    rec.send_columns(f"{base}/{name}", indexes=[rr.TimeColumn("episode", sequence=episodes[ok])],
                                     columns=rr.Scalars.columns(scalars=series[ok]))
    rec.flush()
    rec.disconnect()
    return path
