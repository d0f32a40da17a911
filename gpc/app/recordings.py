"""``gpc inspect`` and ``gpc screenshot``: what a saved recording holds, and what the viewer shows of it."""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from gpc.app.common import EXIT_USAGE, CLIError, ranged, short_value
from gpc.app.outputs import Outputs, writing
from gpc.app.registry import describe_teacher
from viz.inspect import RecordingError, describe_curves, describe_rerun, summarize
from viz.screenshots import ScreenshotError, capture

__all__ = ["SCREENSHOT_VIEWS", "add_inspect", "add_screenshot", "cmd_inspect", "cmd_screenshot"]


def add_screenshot(sub: Any) -> None:
    """The ``screenshot`` subcommand's arguments."""
    parser = sub.add_parser("screenshot", help="save PNGs of a recording as the viewer shows it",
                          description="Open a recording in Rerun's headless viewer and save PNGs of the whole "
                                      "dashboard (one per page of every tab) and of every view with its title "
                                      "bar, each named after its title, and again under short names (policy.png, "
                                      "policy_uncertainty.png, "
                                      "human_uncertainty.png, learning_rate.png, human_state_action.png) for the "
                                      "first action dimension's maps (needs a Vulkan driver; on Debian "
                                      "mesa-vulkan-drivers renders on the CPU).")
    parser.add_argument("recording", type=Path, metavar="RECORDING.rrd")
    parser.add_argument("--out", type=Path, default=Path("screenshots"), help="output folder (default screenshots/)")
    parser.add_argument("--size", type=_window_size, default="1600x1000",
                        help="the viewer's window size, WIDTHxHEIGHT in pixels (default 1600x1000)")
    parser.add_argument("--at", type=ranged(float, 0.0, 1.0, "a fraction"), default=1.0, metavar="FRACTION",
                        help="where on the step timeline, as a fraction of the session (default 1: its end)")
    parser.add_argument("--memory-limit", type=_memory_limit, default=None, metavar="SIZE",
                        help="the headless viewer's memory: a size (4GiB, 512MB) or a share of this machine's "
                             "(25%%; the default)")


def _memory_limit(text: str) -> str:
    from gpc.app.options import _memory_limit as parse

    return parse(text)


def _window_size(text: str) -> str:
    """WIDTHxHEIGHT, each from 200 to 8000 pixels (argparse turns the ValueError into one line, exit 2)."""
    width, sep, height = text.lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit() and 200 <= int(width) <= 8000
            and 200 <= int(height) <= 8000):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels (200–8000 each), e.g. 1600x1000, "
                                         f"got {text!r}")
    return f"{int(width)}x{int(height)}"


def add_inspect(sub: Any) -> None:
    """The ``inspect`` subcommand's arguments."""
    parser = sub.add_parser("inspect", help="summarise recordings",
                            description="Summarise recordings: episodes, returns, corrections and entities (a "
                                        "summary per file; a reproduction's curves.rrd is described as such).")
    parser.add_argument("recording", type=Path, nargs="+", metavar="RECORDING.rrd")
    parser.add_argument("--json", action="store_true", help="print the summaries as JSON (a list for several files)")


def cmd_inspect(args: argparse.Namespace) -> int:
    """``gpc inspect``: one summary per file; an unreadable file is one line on stderr and exit code 2."""
    summaries, failed = [], 0
    for path in args.recording:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                summary = summarize(path)
            except RecordingError as exc:
                print(f"gpc: error: {exc}", file=sys.stderr)
                failed += 1
                continue
        notes = [str(w.message) for w in caught if "no footer" in str(w.message)]
        summaries.append({**summary, "notes": notes})
        if not args.json:
            if len(summaries) > 1:
                print()
            _print_summary(summary)
        for note in notes:
            print(f"gpc: warning: {note}", file=sys.stderr)
    if args.json and summaries:
        print(json.dumps(summaries[0] if len(args.recording) == 1 else summaries, indent=2))
    return EXIT_USAGE if failed else 0


def _print_summary(summary: dict) -> None:
    print(f"{summary['path']} ({summary['bytes'] / 1e6:.1f} MB)")
    kind = summary.get("kind", "session")
    if kind == "curves":
        print(f"  {describe_curves(summary)}")
        print(f"  rerun        {describe_rerun(summary)}")
        return
    if kind in ("foreign", "empty"):
        print("  not a recording of `gpc teach`: " + ("it is empty" if kind == "empty" else
                                                     "it has no episodes, curves or maps of a session"))
    else:
        returns = np.array(summary["returns"])
        session = summary.get("session") or {}
        if session:
            print(f"  session      {describe_session(session)}")
        pad = session.get("pad")
        if isinstance(pad, dict):
            print(f"  pad          {pad.get('name')!r} ({pad.get('api')}, GUID {pad.get('guid')})")
        if session.get("settings"):
            text = ", ".join(f"{k}={short_value(v)}" for k, v in session["settings"].items())
            print(textwrap.fill(text, 116, initial_indent="  settings     ", subsequent_indent=" " * 15))
        if session.get("gpc_version"):
            print(f"  made with    gpc {session['gpc_version']}")
        print(f"  rerun        {describe_rerun(summary)}")
        print(f"  episodes     {summary['episodes']}")
        if returns.size:
            print(f"  returns      first {returns[0]:.1f}, last {returns[-1]:.1f}, best {returns.max():.1f}")
        print(f"  corrections  {summary['corrections']} ({summary['feedback_events']} feedback events)")
        print(f"  dictionary   {summary['dictionary_size']} points at the end")
        if summary.get("credit_delay"):
            print(textwrap.fill(describe_credit(summary["credit_delay"], session), 116,
                                initial_indent="  credit       ", subsequent_indent=" " * 15))
        print(f"  replay       {'yes: `gpc replay` rebuilds the policy' if summary.get('session_log') else 'no'}")
    blueprint = "yes" if summary["has_blueprint"] else "no"
    print(f"  timelines    {', '.join(summary['timelines']) or 'none'}; blueprint: {blueprint}")
    print("  entities")
    width = max((len(e) for e in summary["entities"]), default=0)
    for entity, info in summary["entities"].items():
        print(f"    {entity:{width}s} {info['rows']:7d} rows  {', '.join(info['archetypes']) or 'values'}")


def describe_credit(delays: list, session: dict) -> str:
    """How far back the corrections went over the session: at the first, a quarter, half, three quarters, the last.

    With ``credit_auto`` that is the learner's estimate of the teacher's delay (plus the preset's lead) as it grew.
    """
    values = np.array([v for _, v in delays], dtype=np.float64)
    n = values.size
    marks = sorted({0, n // 4, n // 2, (3 * n) // 4, n - 1})
    fps = session.get("steps_per_second")
    lead = int((session.get("settings") or {}).get("credit_lead") or 0)

    def at(i: int) -> str:
        text = f"{values[i]:g}"
        if fps:
            text += f" ({max(values[i] - lead, 0.0) / float(fps):.2f} s)"
        return f"{text} at correction {i + 1}"

    how = "found by the learner" if (session.get("settings") or {}).get("credit_auto") else "as given"
    seconds = f"; seconds: without the lead of {lead} steps, at {float(fps):g} steps/s" if fps else ""
    return f"steps back ({how}): " + ", ".join(at(i) for i in marks) + seconds


def describe_session(session: dict) -> str:
    """One line: what the recorded session was, from its header (older recordings say less)."""
    parts = [str(session.get("env"))]
    if session.get("study"):
        parts.append(f"study {session['study']}, participant {session.get('participant')}, run {session.get('run')} "
                     f"({session.get('kind')}, {session.get('label')})")
    else:
        learner = str(session.get("learner"))
        if session.get("policy_in"):
            learner += f" (from {session['policy_in']})"
        elif session.get("preset"):
            learner += f" (preset {session['preset']})"
        parts.append(learner)
    if session.get("set"):
        parts.append("set " + ", ".join(f"{k}={v}" for k, v in session["set"].items()))
    if session.get("teacher"):
        parts.append(describe_teacher(session))
    if session.get("evaluation"):
        parts.append("an evaluation without feedback")
    parts.append(f"seed {session.get('seed')}")
    return " · ".join(parts)


def cmd_screenshot(args: argparse.Namespace) -> int:
    """``gpc screenshot``."""
    try:
        summarize(args.recording)  # a clear error for a missing or damaged file before starting a viewer
    except RecordingError as exc:
        raise CLIError(str(exc)) from exc
    with Outputs() as outputs:  # the folder checked and locked before a viewer starts
        outputs.folder(args.out, "the screenshots' folder", need_bytes=SCREENSHOT_BYTES)
        return _capture(args)


SCREENSHOT_BYTES = 50_000_000
"""Room the PNGs may need (a few MB each at 1600×1000, a dozen views)."""


def _capture(args: argparse.Namespace) -> int:
    try:
        with writing(args.out, "the screenshots in"):  # a disk that fills part-way: one line, the PNGs before stay
            saved = capture(args.recording, args.out, SCREENSHOT_VIEWS, window_size=args.size, optional=True,
                            at=args.at, memory_limit=args.memory_limit,
                            progress=lambda text: print(f"gpc screenshot: {text}…", file=sys.stderr))
    except (RecordingError, ScreenshotError) as exc:
        raise CLIError(str(exc)) from exc
    for name, path in saved.items():
        print(f"{name}: {path}")
    return 0


# Short names for the maps the README shows (of the first action dimension); every view is saved as well,
# named after its title.
SCREENSHOT_VIEWS = {
    "policy": "policy P(s)",
    "policy_uncertainty": "policy uncertainty σ_p(s)",
    "human_uncertainty": "human model σ_h(s, P(s))",
    "learning_rate": "learning rate r(s)",
    "human_state_action": "σ_h(s, a)",
}
