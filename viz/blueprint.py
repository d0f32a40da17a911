"""The dashboard's default layout, built in one place, and the newcomer's explanation panel."""

from __future__ import annotations

import re

import rerun.blueprint as rrb
import rerun.blueprint.archetypes as rrba
import rerun.blueprint.encodings as rrbe

__all__ = ["MAP_KINDS", "action_names", "axis_title", "explanation", "make_blueprint", "short_label", "symbol"]

MAP_KINDS = ("policy", "policy_uncertainty", "human_uncertainty", "learning_rate", "human_state_action")

# The event table: the text (which says the episode and step), no entity path or level.
# The body says the episode and its step (as the CLI numbers them); the timelines' columns would only take width.
_EVENT_COLUMNS = rrba.TextLogColumns(
    timeline_columns=[rrbe.TimelineColumn(name, visible=False) for name in ("step", "episode", "wall")],
    text_log_columns=[rrbe.TextLogColumn("EntityPath", visible=False), rrbe.TextLogColumn("LogLevel", visible=False),
                      rrbe.TextLogColumn("Body")],
)

_TITLES = {
    "policy": "policy P(s)",
    "policy_uncertainty": "policy uncertainty σ_p(s)",
    "human_uncertainty": "human model σ_h(s, P(s))",
    "learning_rate": "learning rate r(s)",
    "human_state_action": "σ_h(s, a)",
}


def action_names(spec: object, k: int) -> list[str]:
    """A name per action dimension: the env's, else "action" (one dimension) or "action j"."""
    labels = tuple(getattr(spec, "action_labels", ()) or ())
    return [labels[j] if j < len(labels) else ("action" if k == 1 else f"action {j}") for j in range(k)]


def short_label(label: str) -> str:
    """A coordinate's name without its unit: "angular velocity dθ/dt [rad/s]" → "angular velocity dθ/dt"."""
    return re.sub(r"\s*\[[^\]]*\]\s*$", "", label).strip() or label


def symbol(label: str) -> str:
    """The shortest name of a coordinate, for a title: "angular velocity dθ/dt [rad/s]" → "dθ/dt".

    Its symbol if it has one ("dθ/dt", "y"), else its name or, when that is long, the name's first word
    ("velocity of the car" → "velocity").
    """
    name = short_label(label)
    words = name.split()
    symbols = [w for w in words if len(w) <= 6 and (not w.isascii() or "/" in w or (len(w) == 1 and w.isalpha()))]
    if symbols:
        return symbols[-1]
    return name if len(name) <= 18 else words[0]


def axis_title(label: str) -> str:
    """A map axis's title: the coordinate's label, or its symbol and unit when the name is long.

    "angle θ [rad]" stays; "angular velocity dθ/dt [rad/s]" → "dθ/dt [rad/s]"; "velocity of the car" →
    "velocity" (the explanation panel gives the full names).
    """
    name = short_label(label)
    if len(name) <= 14:
        return label
    unit = label[len(name):].strip()
    return f"{symbol(label)} {unit}".strip()


def held_text(spec: object) -> str:
    """Where σ_h(s, a) holds the slice's second coordinate, for its title ('' for a one-dimensional state).

    σ_h(s, a) spans the first slice coordinate and the action; the second is held at the slice's base, which
    stays put for a whole session unless the maps follow the teaching (more coordinates than the slice's two).
    """
    labels = tuple(getattr(spec, "view_labels", ()) or ())
    u, v = getattr(spec, "slice_dims", (0, 1))
    if u == v:
        return ""
    name = symbol(labels[v]) if v < len(labels) else f"x{v}"
    if _off_slice(spec):
        return f"at the slice's {name}"
    base = getattr(spec, "slice_base", None)
    value = float(base[v]) if base is not None else 0.0
    return f"at {name} = {value:.2g}"


def map_view(kind: str, j: int, name: str, size: int = 64, held: str = "") -> rrb.Spatial2DView:
    """One map with its colour bar and the overlays that belong on it, framed to fill its panel.

    ``held`` says where σ_h(s, a) holds the state's other slice coordinate (``held_text``); its title says it.
    """
    scale = [f"maps/scales/{kind}/a{j}", f"maps/scales/{kind}/a{j}/labels"]
    rows = max(2, size // 2) if kind == "human_state_action" else size
    if kind == "human_state_action":
        contents = [f"maps/{kind}/a{j}/**", f"maps/human_state_action_axes/a{j}", *scale]
    else:
        contents = [f"maps/{kind}/a{j}", "maps/trajectory", f"maps/dictionary/a{j}", f"maps/feedback/a{j}",
                    "maps/axes", *scale]
    pad = max(2.5, size / 16)
    # The map, its tick labels on the left and below, and its colour bar with labels on the right (a label hangs
    # below its point: room under the lowest).
    bounds = rrb.VisualBounds2D(x_range=[-3.6 * pad, size * 1.34], y_range=[-2.4 * pad, rows + 5.0 * pad])
    title = f"{_TITLES[kind]} {held}" if kind == "human_state_action" and held else _TITLES[kind]
    return rrb.Spatial2DView(origin=f"maps/{kind}/a{j}", contents=contents, name=f"{title} · {name}",
                             background=(30, 30, 30), visual_bounds=bounds)


def make_blueprint(spec: object, action_dim: int, is_gp: bool = True, with_keys: bool = False,
                   map_size: int = 64, scene_size: tuple[float, float] | None = None,
                   credit: bool = False) -> rrb.Blueprint:
    """The frame and the explanation beside the maps (a tab per action dimension), the curves below both.

    ``scene_size`` is the size of the env's vector drawing (``viz.frames.Scene``), None for image frames.
    ``credit``: the learner assigns credit (a person's late corrections): a plot of how far back each went.
    """
    names = action_names(spec, action_dim)
    kinds = MAP_KINDS if is_gp else ("policy",)
    held = held_text(spec)
    # Five maps and that action's feedback events fill a 3 × 2 grid per action dimension.
    per_action = [
        rrb.Grid(*(map_view(kind, j, names[j], map_size, held) for kind in kinds),
                 rrb.TextLogView(origin=f"events/feedback/a{j}", name=f"feedback events · {names[j]}",
                                 columns=_EVENT_COLUMNS),
                 grid_columns=3 if is_gp else 2, name=f"maps · {names[j]}")
        for j in range(action_dim)
    ]
    maps = per_action[0] if action_dim == 1 else rrb.Tabs(*per_action, name="maps")
    # The whole session, not a window around the time cursor: learning curves are read end to end.
    whole = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                  end=rrb.TimeRangeBoundary.infinite()))
    # A legend only where there is more than one series to tell apart (one per action dimension, or whose
    # corrections they were), in a corner a session's curves tend to leave free: the first episodes' corrections
    # are few where episodes end fast (a lander that crashes), the rates fall as corrections pile up.
    several = action_dim > 1

    def legend(shown: bool, corner: str) -> rrb.PlotLegend:
        return rrb.PlotLegend(corner=corner, visible=shown)

    # Short titles (the explanation panel says what each one is), and wide plots: Rerun labels the step axis at
    # powers of ten that are far enough apart, so a plot a fifth of the window wide shows one label for a
    # session of a few thousand steps. The learning curves per episode get half the width each, the per-step
    # ones a third.
    curves = rrb.Vertical(
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="curves/return", name="return", axis_x=whole,
                               plot_legend=legend(False, "RightBottom")),
            rrb.TimeSeriesView(origin="curves/corrections", contents=["$origin", "/curves/corrections_by/**"],
                               name="corrections", axis_x=whole, plot_legend=legend(several or with_keys, "LeftTop")),
        ),
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="curves/learning_rate", name="r / r_max", axis_x=whole,
                               plot_legend=legend(several, "RightBottom")),
            rrb.TimeSeriesView(origin="curves/dictionary_size", name="dictionary", axis_x=whole,
                               plot_legend=legend(False, "RightBottom")),
            rrb.TimeSeriesView(origin="curves/query_probability", name="query prob.", axis_x=whole,
                               plot_legend=legend(several, "RightBottom")),
            *([rrb.TimeSeriesView(origin="curves/credit_delay", name="credit delay", axis_x=whole,
                                  plot_legend=legend(False, "RightBottom"))] if credit else []),
        ),
    )
    left = rrb.Vertical(
        _environment_view(scene_size),
        rrb.Tabs(
            *([rrb.TextDocumentView(origin="keys", name="your controls")] if with_keys else []),
            rrb.TextDocumentView(origin="about", name="what you see"),
            *([rrb.TextDocumentView(origin="maps/slice", name="slice")] if _off_slice(spec) else []),
        ),
        row_shares=[1.1, 1.0],
    )
    top = rrb.Horizontal(left, maps, column_shares=[1.0, 2.6])
    return rrb.Blueprint(
        rrb.Vertical(top, curves, row_shares=[2.4, 1.3]),
        rrb.TimePanel(timeline="step", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _environment_view(scene_size: tuple[float, float] | None) -> rrb.Spatial2DView:
    """The env's frames, or its vector drawing on white within the drawing's bounds (``viz.frames.Scene``)."""
    if scene_size is None:
        return rrb.Spatial2DView(origin="env", name="environment")
    width, height = scene_size
    return rrb.Spatial2DView(origin="env", name="environment", background=[255, 255, 255],
                             visual_bounds=rrb.VisualBounds2D(x_range=[0.0, width], y_range=[0.0, height]))


def _off_slice(spec: object) -> bool:
    """Whether the maps hold some state coordinates fixed (more view coordinates than the slice's two)."""
    return len(tuple(getattr(spec, "view_labels", ()) or ())) > 2


def explanation(spec: object, info: object, teacher_label: str = "", blind: bool = False) -> str:
    """Markdown that tells a newcomer what each view shows.

    With ``blind`` (a study's participant is not told which learner they teach) nothing names the learner or
    its algorithm; ``info.learner.name`` is then the neutral label ("method A").
    """
    learner = info.learner
    labels = tuple(getattr(spec, "view_labels", ()) or ())
    dims = getattr(spec, "slice_dims", (0, 1))
    u = labels[dims[0]] if labels else "state 0"
    v = labels[dims[1]] if labels else "state 1"
    gp = learner.has_gp_maps
    cfg = learner.config
    rate = (
        f"r = σ_p + σ_h + c_r with c_r = {cfg.constant_rate:.3g}" if gp and cfg.adaptive_rate
        else f"a constant rate r_c = {cfg.fixed_rate:g}" if gp else "COACH's |H| + c_c"
    )
    held = ("the other state coordinates follow the teaching: at each episode's start they are re-centred on the "
            "mean of the previous episode's corrected states (the *slice* tab says where)"
            if _off_slice(spec) else "the other state coordinates held fixed")
    if not gp and blind:
        return f"""# Teaching {spec.name} with {learner.name}

A {teacher_label or 'teacher'} watches the agent and now and then says **more** (+1, green) or **less**
(−1, red) for an action; each correction moves the policy.

*policy P(s)* is drawn over {u} → and {v} ↑ ({held}), with this episode's path (white) and corrections.
This method draws no uncertainty maps.
"""
    if blind:
        rate = "which this method sets itself"
    if not gp:
        return f"""# Teaching {spec.name} with {learner.name}

A {teacher_label or 'teacher'} watches the agent and now and then says **more** (+1, green) or **less**
(−1, red) for an action; each correction moves the RBF policy by {rate}.

*policy P(s)* is drawn over {u} → and {v} ↑ ({held}), with this episode's path
(white) and corrections. COACH has no notion of uncertainty, so the σ_p, σ_h and learning-rate maps of
GPC do not apply and are not shown.
"""
    return f"""# Teaching {spec.name} with {learner.name}

A {teacher_label or 'teacher'} watches the agent and now and then says **more** (+1, green) or **less**
(−1, red) for an action. Every correction moves the action by the learning rate ({rate}) and enters the
policy's dictionary; the maps change at once.

**Maps** (over {u} → and {v} ↑; {held}). Each has its colour bar on the right, with the values. σ is drawn
on [0, its prior σ] and the learning rate on [c_r, r_max], both on a scale stretched near the top (the cube root
of the drop: the bar's middle is ⅞ of the way up in value), so that the small drops around a single correction
show; a map that would be one colour on that range is drawn on the range it holds (its bar says which).
- *policy P(s)*: the action the agent takes; black dots are the dictionary, the white line is this
  episode's path, green/red dots this episode's corrections.
- *σ_p(s)*: where the policy is unsure (bright: no corrections nearby yet).
- *σ_h(s, P(s))*: the human model's uncertainty at the action the agent takes. It falls where
  corrections pile up at the same state and action, which is what alternating (more, less, more)
  feedback does near the right action.
- *learning rate r(s)*: how far the next correction would move the action: large where the agent has
  not been taught, small where it has been corrected back and forth.
- *σ_h(s, a)*: the human model along {u} (→) against the action (↑), {v} held where its title says, with
  the policy's action drawn as a white curve: uncertainty shrinks where feedback was given.

**Curves**: *return* and *corrections* per episode, *r / r_max* (the learning rate of each correction divided by
its largest possible value), the *dictionary* size, and the active-learning *query prob.* c_a·σ_h + γ_c, one
colour per action dimension.{_credit_text(cfg)} Episodes are numbered from 1, as in the terminal.
Timelines: *step* (global), *episode*, *wall* (seconds).
"""


def _credit_text(cfg: object) -> str:
    """The *credit delay* curve's sentence, for a learner that assigns credit (nothing otherwise)."""
    auto = bool(getattr(cfg, "credit_auto", False))
    if not (auto or getattr(cfg, "credit_delay", 0)):
        return ""
    lead = int(getattr(cfg, "credit_lead", 0))
    how = ("the teacher's reaction delay as the learner estimates it from the session (it is told nothing)"
           if auto else f"the delay it was given ({cfg.credit_delay} steps)")
    return (f" *credit delay*: how many steps back each correction went, a person reacting late: {how}"
            + (f", plus {lead} steps of lead" if lead else "") + ".")
