"""``gpc study plan|run|report``: the command line of a human-teacher study."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from gpc.app.common import CLIError, has_display, plural, terminal_is_there
from gpc.app.options import TeacherOptions, ViewOptions
from gpc.app.study.design import describe_plan, plan
from gpc.app.study.protocol import load_protocol
from gpc.app.study.report import report
from gpc.app.study.session import StudyRunOptions, run_study

__all__ = ["add_study", "cmd_study"]


def add_study(sub: Any) -> None:
    """The ``study`` subcommand and its ``plan``, ``run`` and ``report``."""
    parser = sub.add_parser("study", help="plan, run and report a human-teacher study",
                            description="A human-teacher study as in the paper (Sec. IV-B): see docs/study.md.")
    actions = parser.add_subparsers(dest="study_command", required=True, parser_class=type(parser))
    p = actions.add_parser("plan", help="print the order a participant meets the runs")
    StudyRunOptions.add_to(p, only=("protocol", "participant"))
    p.add_argument("--reveal", action="store_true", help="also name the hidden learners (for the experimenter)")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    r = actions.add_parser("run", help="walk a participant through the study (resumes where it stopped)")
    StudyRunOptions.add_to(r)
    TeacherOptions.add_to(r, only=("teacher", "keys", "pad_map", "pad"), defaults={"teacher": None},
                          choices={"teacher": ("oracle", "keyboard", "terminal", "gamepad")}, help={
                              "teacher": "keyboard: the participant, heard through the X display (the default where "
                                         "there is one); terminal: the participant, typing in this terminal (the "
                                         "default elsewhere); gamepad: the participant, on a gamepad; oracle: a "
                                         "simulated participant, to pilot the study",
                              "keys": "a key map instead of the default",
                              "pad_map": "a gamepad's map instead of the default"})
    ViewOptions.add_to(r, only=("viewer", "map_size", "memory_limit"), help={
        "viewer": "the dashboard of the recorded runs (default: spawn with a display and a person, else none)"})
    o = actions.add_parser("report", help="pool the participants into summary.md, runs.csv and curves.rrd")
    o.add_argument("dir", type=Path, metavar="DIR",
                   help="the folder `gpc study run --out DIR` stores the runs in (DIR/<participant>/<run>/run.json)")
    o.add_argument("--out", type=Path, default=None, metavar="DIR", help="where to write (default: DIR)")


def cmd_study(args: argparse.Namespace) -> int:
    """``gpc study plan|run|report``."""
    if args.study_command == "report":
        try:
            outputs = report(args.dir, args.out)
        except ValueError as exc:
            raise CLIError(str(exc)) from exc
        for path in outputs.values():
            print(path)
        return 0
    options = StudyRunOptions.from_args(args)
    try:
        protocol = load_protocol(options.protocol)
        runs = plan(protocol, options.participant)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    if args.study_command == "plan":
        if args.json:
            print(json.dumps([{**r.public(), **({"learner": r.learner} if args.reveal else {})} for r in runs],
                             indent=2))
        else:
            print(f"{protocol.name}: {options.participant}, {plural(len(runs), 'run')}")
            print(describe_plan(runs, args.reveal))
        return 0
    teacher = TeacherOptions.from_args(args, teacher=args.teacher or ("keyboard" if has_display() else "terminal"))
    if teacher.teacher == "terminal" and not terminal_is_there():
        raise CLIError("the terminal teacher needs this program's input and messages on a terminal; run it in one "
                       "(over SSH: ssh -t), or pilot with --teacher oracle")
    return run_study(protocol, options, teacher, ViewOptions.from_args(args))
