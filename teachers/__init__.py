"""Teachers: where corrective feedback comes from (a simulated oracle, or a person on the keyboard).

Each follows ``gpc.Teacher``: ``advise(state, action)`` returns a ``gpc.Feedback``. ``teachers.models`` puts
human-like errors (reaction delay, lapses, fatigue, a perception threshold, bias, one key at a time, repeated
presses) on top of the oracle.
"""

from teachers.models import (
    Bias,
    Delay,
    Fatigue,
    Lapse,
    ModelledTeacher,
    OneDimension,
    Repeat,
    TeacherModel,
    Threshold,
)
from teachers.oracle import FeedbackSchedule, OracleTeacher, parse_schedule
from teachers.references import REFERENCES

__all__ = [
    "REFERENCES",
    "Bias",
    "Delay",
    "Fatigue",
    "FeedbackSchedule",
    "Lapse",
    "ModelledTeacher",
    "OneDimension",
    "OracleTeacher",
    "Repeat",
    "TeacherModel",
    "Threshold",
    "parse_schedule",
]
