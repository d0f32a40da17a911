"""Opening a Rerun stream from a description of where it goes, in whichever process does the logging."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rerun as rr

__all__ = ["Sinks", "open_stream"]


@dataclass(frozen=True)
class Sinks:
    """Where to send the stream (picklable, so the dashboard worker can open it).

    Attributes:
        save: the ``.rrd`` file to write (None: no file).
        viewer: "spawn" (the native viewer), "serve" (the web viewer) or "none".
        grpc_url: the viewer's gRPC address to stream to (set by ``ViewerProcess``), or None.
    """

    save: Path | None = None
    viewer: str = "none"
    grpc_url: str | None = None

    @property
    def any(self) -> bool:
        """Whether the stream goes anywhere."""
        return self.save is not None or self.viewer != "none"


def open_stream(sinks: Sinks, blueprint: Any, application_id: str = "gpc") -> Any:
    """A recording stream connected to ``sinks``, with ``blueprint`` as its default layout."""
    rec = rr.RecordingStream(application_id)
    targets: list = []
    if sinks.save is not None:
        sinks.save.parent.mkdir(parents=True, exist_ok=True)
        targets.append(rr.FileSink(str(sinks.save)))
    if sinks.grpc_url is not None:
        targets.append(rr.GrpcSink(url=sinks.grpc_url))
    if targets:
        rec.set_sinks(*targets, default_blueprint=blueprint)
    if sinks.viewer == "spawn" and sinks.grpc_url is not None:
        # A native viewer restores the layout it saved last time unless told to show this one.
        rec.send_blueprint(blueprint, make_active=True)
    return rec
