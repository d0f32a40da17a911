"""Teachers: where corrective feedback comes from (a simulated oracle, or a person on the keyboard).

Each follows ``gpc.Teacher``: ``advise(state, action)`` returns a ``gpc.Feedback``.
"""

from teachers.oracle import FeedbackSchedule, OracleTeacher, parse_schedule
from teachers.references import REFERENCES

__all__ = ["REFERENCES", "FeedbackSchedule", "OracleTeacher", "parse_schedule"]
