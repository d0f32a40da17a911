"""Where a session's Rerun stream goes: a file, a native viewer, the web viewer, or several.

Rerun's example pattern: the entry point decides save / spawn / serve, and the logging code never knows.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

__all__ = ["Sinks", "open_stream"]


@dataclass(frozen=True)
class Sinks:
    """Where to send the stream.

    Attributes:
        save: the ``.rrd`` file to write (None: no file).
        viewer: "spawn" (the native viewer), "serve" (the web viewer on this machine) or "none".
    """

    save: Path | None = None
    viewer: str = "none"

    @property
    def any(self) -> bool:
        """Whether the stream goes anywhere."""
        return self.save is not None or self.viewer != "none"

    @property
    def url(self) -> str | None:
        """The web viewer's address in serve mode: the viewer on port 9090 reads the stream served on 9876."""
        if self.viewer != "serve":
            return None
        return "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"


def open_stream(sinks: Sinks, blueprint: rrb.Blueprint, application_id: str = "gpc") -> rr.RecordingStream:
    """A recording stream connected to ``sinks``, with ``blueprint`` as its default layout."""
    if sinks.viewer not in ("spawn", "serve", "none"):
        raise ValueError(f"viewer must be spawn, serve or none, got {sinks.viewer!r}")
    rec = rr.RecordingStream(application_id)
    targets: list = []
    if sinks.save is not None:
        sinks.save.parent.mkdir(parents=True, exist_ok=True)
        targets.append(rr.FileSink(str(sinks.save)))
    if sinks.viewer == "serve":
        targets.append(rr.GrpcServerSink())
    elif sinks.viewer == "spawn":
        # The venv's own viewer, which need not be on PATH when gpc runs as .venv/bin/gpc.
        beside = Path(sys.executable).with_name("rerun")
        rr.spawn(connect=False, recording=rec, executable_path=str(beside) if beside.exists() else None)
        targets.append(rr.GrpcSink())
    if targets:
        rec.set_sinks(*targets, default_blueprint=blueprint)
    if sinks.viewer == "spawn":
        # A native viewer restores the layout it saved last time unless told to show this one.
        rec.send_blueprint(blueprint, make_active=True)
    if sinks.viewer == "serve":
        rr.serve_web_viewer(open_browser=False, connect_to="rerun+http://127.0.0.1:9876/proxy")
    return rec
