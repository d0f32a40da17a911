"""Observers that show a teaching session: the Rerun dashboard and its maps."""

__all__ = ["LearnerMaps", "RerunDashboard", "SliceGrid"]


def __getattr__(name: str):  # loaded on first use: a command that only reads recordings need not load Rerun
    if name == "RerunDashboard":
        from viz.dashboard import RerunDashboard

        return RerunDashboard
    if name in ("LearnerMaps", "SliceGrid"):
        import viz.maps

        return getattr(viz.maps, name)
    raise AttributeError(f"module 'viz' has no attribute {name!r}")
