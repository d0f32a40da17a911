"""Opening a Rerun stream from a description of where it goes, in whichever process does the logging."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rerun as rr

__all__ = ["Sinks", "memory_stream", "open_stream", "write_whole"]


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


def memory_stream(application_id: str, blueprint: Any = None) -> tuple[Any, Any]:
    """A recording stream kept in memory, and its buffer: for files made at once (curves, a search's trials).

    ``write_whole`` then writes the file whole or not at all. Rerun's own file sink writes on a thread of its
    own, where a full disk or the file-size limit is an ERROR on stderr that the caller never hears of (and a
    flush that may wait forever).
    """
    rec = rr.RecordingStream(application_id)
    memory = rec.memory_recording()
    if blueprint is not None:
        rec.send_blueprint(blueprint, make_active=False, make_default=True)
    return rec, memory


def write_whole(rec: Any, memory: Any, path: Path) -> Path:
    """Write what ``memory_stream``'s stream logged to ``path`` (atomically; an ``OSError`` if it cannot be)."""
    from gpc._files import atomic_write

    rec.flush()
    data = memory.drain_as_bytes()
    rec.disconnect()
    return atomic_write(path, data)
