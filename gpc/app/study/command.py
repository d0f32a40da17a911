"""``gpc study plan|run|report``: the command line of a human-teacher study."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from gpc.app.common import CLIError, plural
from gpc.app.study.design import describe_plan, plan
from gpc.app.study.protocol import load_protocol
from gpc.app.study.report import report
from gpc.app.study.session import run_study

__all__ = ["add_study", "cmd_study"]


def add_study(sub: Any) -> None:
    """The ``study`` subcommand and its ``plan``, ``run`` and ``report``."""
    from gpc.app.common import count

    parser = sub.add_parser("study", help="plan, run and report a human-teacher study",
                            description="A human-teacher study as in the paper (Sec. IV-C): see docs/study.md.")
    actions = parser.add_subparsers(dest="study_command", required=True, parser_class=type(parser))
    p = actions.add_parser("plan", help="print the order a participant meets the runs")
    p.add_argument("protocol", type=Path, metavar="PROTOCOL.toml")
    p.add_argument("--participant", required=True, metavar="ID")
    p.add_argument("--reveal", action="store_true", help="also name the hidden learners (for the experimenter)")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    r = actions.add_parser("run", help="walk a participant through the study (resumes where it stopped)")
    r.add_argument("protocol", type=Path, metavar="PROTOCOL.toml")
    r.add_argument("--participant", required=True, metavar="ID")
    r.add_argument("--out", required=True, type=Path, metavar="DIR", help="where the runs are stored")
    r.add_argument("--teacher", default=None, choices=("oracle", "keyboard", "terminal"),
                   help="keyboard: the participant, heard through the X display (the default where there is "
                        "one); terminal: the participant, typing in this terminal (the default elsewhere); "
                        "oracle: a simulated participant, to pilot the study")
    r.add_argument("--keys", type=Path, default=None, metavar="FILE", help="a key map instead of the default")
    r.add_argument("--viewer", default=None, choices=("spawn", "serve", "none"),
                   help="the dashboard of the recorded runs (default: spawn with a display and a person, else none)")
    r.add_argument("--map-size", type=count, default=64, help="grid points per side of the maps (default 64)")
    r.add_argument("--no-record", action="store_true", help="write no recordings (rows and policies only)")
    r.add_argument("--no-questionnaire", action="store_true", help="skip the questions after the recorded runs")
    r.add_argument("--max-runs", type=count, default=None, metavar="N",
                   help="stop after N runs this time (run the command again to continue)")
    o = actions.add_parser("report", help="pool the participants into summary.md, runs.csv and curves.rrd")
    o.add_argument("dir", type=Path, metavar="DIR")
    o.add_argument("--out", type=Path, default=None, metavar="DIR", help="where to write (default: DIR)")


def cmd_study(args: argparse.Namespace) -> int:
    """``gpc study plan|run|report``."""
    from gpc.app.common import has_display, terminal_is_there

    try:
        if args.study_command == "report":
            outputs = report(args.dir, args.out)
            for path in outputs.values():
                print(path)
            return 0
        protocol = load_protocol(args.protocol)
        runs = plan(protocol, args.participant)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    if args.study_command == "plan":
        if args.json:
            print(json.dumps([{**r.public(), **({"learner": r.learner} if args.reveal else {})} for r in runs],
                             indent=2))
        else:
            print(f"{protocol.name}: {args.participant}, {plural(len(runs), 'run')}")
            print(describe_plan(runs, args.reveal))
        return 0
    if args.teacher is None:
        args.teacher = "keyboard" if has_display() else "terminal"
    if args.teacher == "terminal" and not terminal_is_there():
        raise CLIError("the terminal teacher needs this program's input and messages on a terminal; run it in one "
                       "(over SSH: ssh -t), or pilot with --teacher oracle")
    if args.viewer is None:
        args.viewer = "spawn" if has_display() and args.teacher != "oracle" else "none"
    if not 4 <= args.map_size <= 512:
        raise CLIError(f"--map-size must be from 4 to 512, got {args.map_size}")
    return run_study(protocol, args.participant, args.out, args)
