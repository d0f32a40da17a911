"""How a session is watched: the viewer it opens, where its stream goes, and the dashboard worker that logs it.

``gpc teach``, ``gpc evaluate`` and ``gpc study run`` open their viewer with ``open_viewer`` and their
dashboard with ``dashboard_for``, from the same ``ViewOptions``. Rerun's example pattern: the entry point decides
save / spawn / serve (``viz.stream.Sinks``), and the logging code never knows.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gpc.app.common import CLIError, has_display
from gpc.loop import Observer

if TYPE_CHECKING:
    from gpc.app.options import ViewOptions
    from gpc.app.sinks import ViewerProcess

__all__ = ["KeepOpen", "abandon", "dashboard_for", "open_viewer", "viewer_hint"]


def open_viewer(view: ViewOptions, default: str, stack: contextlib.ExitStack) -> tuple[str, ViewerProcess | None]:
    """The viewer of ``--viewer`` (``default`` when not given), started, and stopped with ``stack`` if it serves.

    A viewer asked for that cannot start is a ``CLIError``; the default one (a window where a display is set)
    that cannot is one note, and the session goes on without it. A native viewer stays open after the session:
    it is the user's window.

    Returns:
        The mode ("spawn", "serve" or "none") and the process (None for "none").
    """
    from gpc.app.sinks import ViewerError, ViewerProcess

    mode = view.viewer or default
    if mode == "none":
        return mode, None
    try:
        process = ViewerProcess(mode, bind=view.bind, port=view.port, web_port=view.web_port,
                                memory_limit=view.memory_limit).start()
    except ViewerError as exc:
        if view.viewer is not None:  # asked for: the user must hear it failed
            raise CLIError(str(exc)) from exc
        # The default (a display is set): the session goes on without a window, as it would without one.
        print(f"gpc: note: no viewer window ({str(exc).split('; if the display')[0]}); teaching without one "
              "(--viewer serve shows it in a browser, --viewer none skips this)", file=sys.stderr)
        return "none", None
    if mode == "serve":
        stack.callback(process.stop)
    return mode, process


def dashboard_for(spec: Any, env: Any, save: Path | None, mode: str, process: ViewerProcess | None,
                  view: ViewOptions, *, person: bool, paced: bool, label: str, keys_text: str = "",
                  session: dict | None = None, cue_threshold: float | None = None, blind: bool = False) -> Any:
    """The dashboard worker of a session, recording to ``save`` and streaming to the viewer.

    A person watches in real time: every frame, and in a paced session the maps follow every correction (a
    worker that falls behind skips states); an unpaced one keeps a map state after every fifth correction and a
    frame five times a second of the session's own clock.
    """
    from viz.worker import BackgroundDashboard, DashboardOptions

    env_fps = float(env.metadata.get("render_fps") or 30)
    frame_hz = view.frame_hz if view.frame_hz is not None else (0.0 if person else 5.0)
    frame_every = max(1, round(env_fps / frame_hz)) if frame_hz > 0 else 1
    map_every = view.map_every if view.map_every is not None else (1 if paced else 5)
    options = DashboardOptions(
        save=save, viewer=mode, grpc_url=process.grpc_url if process is not None else None, map_size=view.map_size,
        map_every=map_every, frame_every=frame_every, teacher_label=label, keys_text=keys_text, live=paced,
        blind=blind, cue_threshold=cue_threshold, session=session)
    return BackgroundDashboard(spec, options)


def viewer_hint(path: Path) -> str:
    """The command that opens a recording where the user is: the native viewer with a display, else the web one."""
    from gpc.app.sinks import rerun_executable

    command = rerun_executable()
    if Path(command).is_absolute():
        with contextlib.suppress(ValueError):
            command = str(Path(command).relative_to(Path.cwd()))
    if has_display():
        return f"{command} {path}"
    return f"{command} --web-viewer --bind 127.0.0.1 {path}"  # this machine only, as --viewer serve


class KeepOpen(Observer):
    """Forwards every event but the session's end: the caller closes the dashboard after the policy is saved."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def on_session_start(self, info: Any) -> None:
        """Forwarded."""
        self.inner.on_session_start(info)

    def on_episode_start(self, episode: int, state: np.ndarray) -> None:
        """Forwarded."""
        self.inner.on_episode_start(episode, state)

    def on_step(self, event: Any) -> None:
        """Forwarded."""
        self.inner.on_step(event)

    def on_episode_end(self, record: Any) -> None:
        """Forwarded."""
        self.inner.on_episode_end(record)


def abandon(dashboard: Any) -> None:
    """Stop the dashboard worker now instead of waiting for it to catch up (a signal while waiting)."""
    process = getattr(dashboard, "_process", None)
    if process is not None and process.is_alive():
        process.kill()  # the worker ignores SIGINT and SIGTERM, which reach the whole process group
        process.join(5)
