"""Screenshots of a recording as a person sees it, from Rerun's headless viewer.

The viewer renders through Vulkan; on a machine without a GPU, Debian's ``mesa-vulkan-drivers`` (lavapipe)
does it on the CPU. Used by ``gpc screenshot`` (the README's pictures) and by the tests.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["ScreenshotError", "capture", "image_stats"]


class ScreenshotError(RuntimeError):
    """The headless viewer could not start or render."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rerun_executable() -> str:
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else "rerun"


def _wait_stable(client: object, timeout: float = 12.0) -> None:
    """Small screenshots until two in a row are identical: toasts gone, plot bounds settled."""
    deadline = time.monotonic() + timeout
    previous = None
    while time.monotonic() < deadline:
        current = client.take_screenshot(max_size=480)
        if current == previous:
            return
        previous = current
        time.sleep(0.3)


def capture(
    recording: str | Path,
    out_dir: str | Path,
    views: dict[str, str] | None = None,
    window_size: str = "1600x1000",
    timeline: str = "step",
    optional: bool = False,
) -> dict[str, Path]:
    """Open ``recording`` in a headless viewer at its last step and save PNGs.

    Args:
        recording: the ``.rrd`` file.
        out_dir: where the PNGs go.
        views: output name → a piece of a view's title (e.g. ``{"policy": "policy P(s)"}``); the whole
            viewer is always saved as ``dashboard.png``.
        window_size: the viewer's window, e.g. "1600x1000".
        timeline: the timeline whose end is shown.
        optional: skip named views that the recording does not have (instead of an error).

    Returns:
        Output name → PNG path.
    """
    from rerun.experimental import ViewerClient

    recording = Path(recording).resolve()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    env = {**os.environ, "RERUN_APP_ONLY": "true"}
    runtime = out_dir / ".xdg"
    runtime.mkdir(mode=0o700, exist_ok=True)
    env.setdefault("XDG_RUNTIME_DIR", str(runtime))
    proc = subprocess.Popen(
        [_rerun_executable(), "--headless", "--window-size", window_size, "--port", str(port), "--hide-welcome-screen"],
        env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    try:
        client = None
        deadline = time.monotonic() + 30
        while client is None:
            if proc.poll() is not None:
                err = proc.stderr.read().decode(errors="replace")[-800:] if proc.stderr else ""
                raise ScreenshotError(
                    "the headless Rerun viewer exited before rendering; it needs a Vulkan driver "
                    f"(Debian: apt-get install mesa-vulkan-drivers). Its last words: {err.strip()}"
                )
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
            except Exception:
                client = None
                if time.monotonic() > deadline:
                    raise ScreenshotError("the headless Rerun viewer did not answer within 30 s") from None
                time.sleep(0.1)
        client.open(str(recording))
        deadline = time.monotonic() + 60
        while True:
            state = client.get_state()
            if not state.loading and any(r.timelines for r in state.recordings):
                break
            if time.monotonic() > deadline:
                raise ScreenshotError(f"the viewer did not finish loading {recording}")
            time.sleep(0.1)
        ends = [t.end for r in state.recordings for t in r.timelines if t.name == timeline]
        if ends:
            client.set_time(timeline, sequence=int(max(ends)), play_state="paused")
        _wait_stable(client)
        saved = {"dashboard": out_dir / "dashboard.png"}
        client.save_screenshot(str(saved["dashboard"].resolve()))
        known = [(str(v.view_id), str(v.name)) for v in client.get_state().views]
        for name, title in (views or {}).items():
            match = [vid for vid, vname in known if title in vname]
            if not match and optional:
                continue
            if not match:
                raise ScreenshotError(f"no view titled like {title!r}; the views are {[n for _, n in known]}")
            path = out_dir / f"{name}.png"
            for view_id in match:  # views in a tab that is not shown cannot be captured: try the next one
                try:
                    client.save_screenshot(str(path.resolve()), view_id=view_id)
                except ConnectionError:
                    continue
                saved[name] = path
                break
            else:
                raise ScreenshotError(f"no view titled like {title!r} is on screen to capture")
        return saved
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(proc.pid, signal.SIGKILL)


def image_stats(path: str | Path) -> dict[str, float]:
    """Width, height, mean, standard deviation and number of distinct colours of a PNG."""
    from PIL import Image  # Pillow comes with rerun-sdk

    pixels = np.asarray(Image.open(path).convert("RGB"))
    flat = pixels.reshape(-1, 3)
    return {
        "width": pixels.shape[1], "height": pixels.shape[0], "mean": float(pixels.mean()),
        "std": float(pixels.std()), "colours": int(len(np.unique(flat, axis=0))),
    }
