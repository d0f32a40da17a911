"""Observers that show a teaching session: the Rerun dashboard and its maps."""

from viz.dashboard import RerunDashboard
from viz.maps import LearnerMaps, SliceGrid

__all__ = ["LearnerMaps", "RerunDashboard", "SliceGrid"]
