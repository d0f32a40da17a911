"""Teachers: where corrective feedback comes from (a simulated oracle, or a person on the keyboard)."""

from teachers.base import Teacher
from teachers.oracle import FeedbackSchedule, OracleTeacher, parse_schedule
from teachers.references import REFERENCES

__all__ = ["REFERENCES", "FeedbackSchedule", "OracleTeacher", "Teacher", "parse_schedule"]
