"""The curves.rrd of `gpc reproduce` and `gpc study report`, read back: every pane full, legends off the curves,
colours told apart, and each file saying what made it."""

import numpy as np
import pytest

from viz.curves import legend_corner, write_curves
from viz.inspect import describe_curves, read_blueprint, read_components, summarize

CORNERS = {1: "LeftTop", 2: "RightTop", 3: "LeftBottom", 4: "RightBottom"}
KINDS = {1: "Tabs", 2: "Horizontal", 3: "Vertical", 4: "Grid"}


def runs(rng, n, episodes, start, end):
    """``n`` seeds' per-episode results, rising from ``start`` to ``end`` with some noise."""
    out = []
    for _ in range(n):
        returns = np.linspace(start, end, episodes) + rng.normal(0, abs(end - start) * 0.03, episodes)
        corrections = np.linspace(30, 5, episodes) + rng.normal(0, 1, episodes)
        out.append({"episodes": [{"return": float(r), "corrections": float(c), "normalised_learning_rate": 0.5,
                                  "feedback_rate": 0.1} for r, c in zip(returns, corrections, strict=True)],
                    "eval_return": float(returns[-1])})
    return out


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    """The robustness study's shape: 3 environments × 2 γ × 2 error rates × 3 learners, 3 seeds of 20 episodes."""
    from gpc.app.experiments.report import Cell

    rng = np.random.default_rng(0)
    cells = [Cell("robustness", env, learner, "", e, g,
                  results=runs(rng, 3, 20, low, low + (high - low) * skill * (1 - e)))
             for env, (low, high) in {"pendulum": (-1100, -200), "cartpole": (60, 200),
                                      "lunarlander": (-130, 200)}.items()
             for learner, skill in (("gpc", 1.0), ("gpc-ns", 0.7), ("coach", 0.4))
             for e in (0.0, 0.2) for g in (0.05, 0.2)]
    return write_curves(tmp_path_factory.mktemp("reproduce") / "curves.rrd", cells)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A pilot study's report: 2 environments, GPC against COACH, 4 participants of 12 episodes."""
    from gpc.app.study.report import _Cell

    rng = np.random.default_rng(1)
    cells = []
    for env in ("pendulum", "cartpole"):
        for learner, label, skill in (("coach", "method A", 0.5), ("gpc", "method B", 1.0)):
            cell = _Cell(env, learner, label)
            for participant in ("P1", "P2", "P3", "P4"):
                cell.per_participant[participant] = runs(rng, 1, 12, -1100, -1100 + 900 * skill)
            cells.append(cell)
    return write_curves(tmp_path_factory.mktemp("study") / "curves.rrd", cells, quantities=("return", "corrections"))


def layout(path):
    """The stored blueprint's containers (kind, children) and views (title, origin, legend corner)."""
    blueprint = read_blueprint(path)
    containers, views = {}, {}
    for entity, fields in blueprint.items():
        if "ContainerBlueprint:container_kind" in fields:
            contents = fields.get("ContainerBlueprint:contents") or []
            containers[entity.lstrip("/")] = (KINDS[fields["ContainerBlueprint:container_kind"]],
                                              [contents] if isinstance(contents, str) else contents)
        if "ViewBlueprint:space_origin" in fields:
            legend = blueprint.get(f"{entity}/PlotLegend", {})
            views[entity.lstrip("/")] = (fields["ViewBlueprint:display_name"], fields["ViewBlueprint:space_origin"],
                                         CORNERS.get(legend.get("PlotLegend:corner")))
    return containers, views


def contents(path):
    """Every series of the file in one pass: entity (unescaped) → values, legend name and colour."""
    values = read_components(path, "Scalars:scalars", timeline="episode")
    names = read_components(path, "SeriesLines:names", static=True)
    colours = read_components(path, "SeriesLines:colors", static=True)
    out = {}
    for entity, (_, rows) in values.items():
        rgba = int(colours[entity][1][0][0])
        # "=" in an entity path is escaped in the file
        out[entity.replace("\\", "")] = (names[entity][1][0][0], ((rgba >> 24) & 255, (rgba >> 16) & 255,
                                                                   (rgba >> 8) & 255), np.array([v[0] for v in rows]))
    return out


def drawn(series, origin):
    """Every line of a plot (means and band edges)."""
    return [values for entity, (_, _, values) in series.items() if entity.startswith(f"/{origin}/")]


def means(series, origin):
    """Each cell's mean curve in a plot: entity → (legend name, colour, values)."""
    return {entity: row for entity, row in series.items() if entity.startswith(f"/{origin}/mean/")}


def test_the_study_report_curves_say_what_they_are_and_leave_no_pane_empty(study):
    summary = summarize(study)
    assert summary["kind"] == "curves" and summary["curves"]["title"] == "the curves of `gpc study report`"
    assert describe_curves(summary).startswith("the curves of `gpc study report`: ")
    containers, views = layout(study)
    assert "Grid" not in {kind for kind, _ in containers.values()}  # rows of plots: no empty cells
    assert len(views) == 4 and all(len(children) <= 3 for _, children in containers.values())
    rows = [children for kind, children in containers.values() if kind == "Horizontal"]
    assert sorted(len(r) for r in rows) == [2, 2]  # a row per environment: its return and its corrections
    series = contents(study)
    for title, origin, _ in views.values():
        assert means(series, origin), f"{title} is empty"


def test_reproduction_curves_keep_to_a_few_plots_a_page_with_legends_off_the_curves_and_colours_apart(reproduction):
    summary = summarize(reproduction)
    assert summary["curves"]["title"] == "the curves of `gpc reproduce`"
    containers, views = layout(reproduction)
    tabs = [children for kind, children in containers.values() if kind == "Tabs"]
    assert len(tabs) == 1 and len(tabs[0]) == 6  # a tab per environment and γ: six
    assert all(len(children) <= 3 for kind, children in containers.values() if kind == "Horizontal")
    families = {}
    series = contents(reproduction)
    for title, origin, corner in views.values():
        plotted = means(series, origin)
        assert len(plotted) == 6, title  # 3 learners × 2 error rates
        names = [name for name, _, _ in plotted.values()]
        # The plot's title says the environment and γ: the legend says only what differs.
        assert all("γ" not in name and title.split(" · ")[1] not in name for name in names), names
        assert sorted(names) == sorted(f"{learner}, e={e:g}" for learner in ("gpc", "gpc-ns", "coach")
                                       for e in (0.0, 0.2))
        colours = np.array([colour for _, colour, _ in plotted.values()], dtype=float)
        distance = np.linalg.norm(colours[:, None] - colours[None], axis=2)
        assert distance[np.triu_indices(len(colours), 1)].min() > 40, (title, colours)
        for name, colour, _ in plotted.values():  # a learner keeps its colour in every plot
            families.setdefault(name, set()).add(colour)
        # The legend sits where the curves leave most room, judged on what the file holds.
        assert corner == legend_corner(drawn(series, origin), len(plotted))
    assert all(len(colours) == 1 for colours in families.values()), families


def test_the_legend_goes_where_the_curves_are_not():
    rising = [np.linspace(0, 1, 30), np.linspace(0, 0.9, 30)]
    assert legend_corner(rising, 2) in ("RightBottom", "LeftTop")
    falling = [np.linspace(1, 0, 30), np.linspace(0.9, 0, 30)]
    assert legend_corner(falling, 2) in ("RightTop", "LeftBottom")
    low_then_high = [np.r_[np.zeros(15), np.ones(15)]]
    assert legend_corner(low_then_high, 1) in ("LeftTop", "RightBottom")
