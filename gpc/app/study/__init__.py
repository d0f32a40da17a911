"""``gpc study plan|run|report``: the paper's human study (Sec. IV-B, V-C) as a protocol anyone can run.

In the paper, participants teach every learner on every environment four times, two practice ("dummy") runs
to get acquainted and then two recorded runs, single blind: they are not told which algorithm they teach.
Fig. 10 is the average return of the recorded runs. Here a TOML protocol (docs/study-example.toml) says what
the study is; ``plan`` prints the order a participant meets the runs (the learners counterbalanced with a
balanced Latin square within each environment, shown only as "method A", "method B"); ``run`` walks a person
(or, to pilot it, the oracle) through the runs and stores each under ``OUT/<participant>/``, resuming at the
first unfinished run; ``report`` pools the participants into ``summary.md``, ``runs.csv`` and ``curves.rrd``.
"""

from gpc.app.study.command import add_study, cmd_study
from gpc.app.study.design import (
    StudyRun,
    balanced_latin_square,
    blind_labels,
    describe_plan,
    participant_index,
    plan,
)
from gpc.app.study.protocol import TLX_SCALES, Condition, Protocol, load_protocol, parse_protocol
from gpc.app.study.report import paired_test, report
from gpc.app.study.session import StudyRunOptions, run_study

__all__ = [
    "TLX_SCALES",
    "Condition",
    "Protocol",
    "StudyRun",
    "StudyRunOptions",
    "add_study",
    "balanced_latin_square",
    "blind_labels",
    "cmd_study",
    "describe_plan",
    "load_protocol",
    "paired_test",
    "parse_protocol",
    "participant_index",
    "plan",
    "report",
    "run_study",
]
