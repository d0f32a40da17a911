"""Teachers: where corrective feedback comes from (a simulated oracle, or a person on the keyboard).

Each follows ``gpc.Teacher``: ``advise(state, action)`` returns a ``gpc.Feedback``. ``teachers.models`` puts
human-like errors (reaction delay, lapses, fatigue, a perception threshold, bias, one key at a time, repeated
presses, a key held while the error lasts, anticipation) on top of the oracle.
"""

from teachers.models import (
    Anticipate,
    Bias,
    Delay,
    Fatigue,
    Hold,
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
    "Anticipate",
    "Bias",
    "Delay",
    "Fatigue",
    "FeedbackSchedule",
    "Hold",
    "Lapse",
    "ModelledTeacher",
    "OneDimension",
    "OracleTeacher",
    "Repeat",
    "TeacherModel",
    "Threshold",
    "parse_schedule",
]
