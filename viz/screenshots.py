"""Screenshots of a recording as a person sees it, from Rerun's headless viewer.

The viewer renders through Vulkan; on a machine without a GPU, Debian's ``mesa-vulkan-drivers`` (lavapipe)
does it on the CPU. Used by ``gpc screenshot`` (the README's pictures) and by the tests.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["ScreenshotError", "capture", "image_stats", "last_words", "view_file_name"]


class ScreenshotError(RuntimeError):
    """The headless viewer could not start or render."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def last_words(stderr: str) -> str:
    """What a process that died said about why, in one line: its last error line, without terminal colours."""
    lines = [_ANSI.sub("", line).strip() for line in stderr.splitlines()]
    lines = [line for line in lines if line]
    errors = [line for line in lines if "error" in line.lower()]
    return (errors or lines or [""])[-1][:300]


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


def view_file_name(title: str) -> str:
    """A file name for a view's title: "policy P(s) · main engine" → "policy-P-s-main-engine"."""
    slug = re.sub(r"[^0-9A-Za-z_]+", "-", title.replace("σ", "sigma")).strip("-")
    return slug or "view"


def capture(
    recording: str | Path,
    out_dir: str | Path,
    views: dict[str, str] | None = None,
    window_size: str = "1600x1000",
    timeline: str = "step",
    optional: bool = False,
    at: float = 1.0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Path]:
    """Open ``recording`` in a headless viewer and save PNGs of the whole viewer and of every view.

    Every tab is shown in turn (views in a hidden tab cannot be captured), so a learner with several action
    dimensions gets every map of every dimension: ``dashboard.png`` (and ``dashboard-<tab>.png`` for the other
    tabs) and one PNG per view, named after its title.

    Args:
        recording: the ``.rrd`` file.
        out_dir: where the PNGs go.
        views: extra output names → a piece of a view's title (e.g. ``{"policy": "policy P(s)"}``), saved
            under those names too.
        window_size: the viewer's window, e.g. "1600x1000".
        timeline: the timeline the time cursor is set on.
        optional: skip named views that the recording does not have (instead of an error).
        at: where on the timeline, as a fraction of its length (1: its end).
        progress: called with a short line at each stage.

    Returns:
        Output name → PNG path.
    """
    from rerun.experimental import ViewerClient

    say = progress or (lambda text: None)
    recording = Path(recording).resolve()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    runtime = tempfile.TemporaryDirectory(prefix="gpc-viewer-")
    env = {**os.environ, "RERUN_APP_ONLY": "true", "XDG_RUNTIME_DIR": runtime.name}
    previous = signal.getsignal(signal.SIGTERM)

    stopped: list[int] = []

    def stop(signum: int, frame: object) -> None:  # SIGTERM must not leave the viewer behind
        stopped.append(signum)
        raise ScreenshotError("stopped by SIGTERM")

    signal.signal(signal.SIGTERM, stop)
    say("starting the headless viewer")
    proc = subprocess.Popen(
        [_rerun_executable(), "--headless", "--window-size", window_size, "--port", str(port), "--hide-welcome-screen"],
        env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    try:
        client = None
        deadline = time.monotonic() + 30
        while client is None:
            if proc.poll() is not None:
                said = last_words(proc.stderr.read().decode(errors="replace") if proc.stderr else "")
                if "vulkan" in said.lower() or "adapter" in said.lower() or not said:
                    raise ScreenshotError("the headless Rerun viewer exited before rendering; it needs a Vulkan "
                                          f"driver (Debian: apt-get install mesa-vulkan-drivers). It said: {said}")
                raise ScreenshotError(f"the headless Rerun viewer exited before rendering: {said}")
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
            except Exception:
                if stopped:  # the signal's error, raised inside the client: not a viewer still starting
                    raise ScreenshotError("stopped by SIGTERM") from None
                client = None
                if time.monotonic() > deadline:
                    raise ScreenshotError("the headless Rerun viewer did not answer within 30 s") from None
                time.sleep(0.1)
        say(f"loading {recording.name}")
        client.open(str(recording))
        deadline = time.monotonic() + 60
        while True:
            state = client.get_state()
            if not state.loading and any(r.timelines for r in state.recordings):
                break
            if time.monotonic() > deadline:
                raise ScreenshotError(f"the viewer did not finish loading {recording}")
            time.sleep(0.1)
        spans = [(t.start, t.end) for r in state.recordings for t in r.timelines if t.name == timeline]
        if spans:
            start, end = min(a for a, _ in spans), max(b for _, b in spans)
            client.set_time(timeline, sequence=int(round(start + at * (end - start))), play_state="paused")
        saved: dict[str, Path] = {}
        titles = {str(v.view_id): str(v.name) for v in client.get_state().views}
        wanted = dict(views or {})
        found = {name: False for name in wanted}
        for tab_index, (tab_name, hidden) in enumerate(_tab_pages(client)):
            _wait_stable(client)
            shot = "dashboard" if tab_index == 0 else f"dashboard-{view_file_name(tab_name)}"
            saved[shot] = out_dir / f"{shot}.png"
            say(f"saving {saved[shot].name}")
            client.save_screenshot(str(saved[shot].resolve()))
            for view_id, title in titles.items():
                path = out_dir / f"{view_file_name(title)}.png"
                if path.name in {p.name for p in saved.values()} or _plain_id(view_id) in hidden:
                    continue  # asking for a view of another tab leaves an error notice over later pictures
                try:
                    client.save_screenshot(str(path.resolve()), view_id=view_id)
                except ConnectionError:  # in a tab that is not shown now: captured when its tab is
                    continue
                saved[path.stem] = path
                for name, piece in wanted.items():
                    if piece in title and not found[name]:
                        found[name] = True
                        alias = out_dir / f"{name}.png"
                        if alias != path:  # a name that is the view's own file name needs no copy
                            shutil.copyfile(path, alias)
                        saved[name] = alias
        missing = [name for name, ok in found.items() if not ok]
        if missing and not optional:
            raise ScreenshotError(f"no view titled like {[wanted[m] for m in missing]}; the views are "
                                  f"{sorted(titles.values())}")
        return saved
    finally:
        signal.signal(signal.SIGTERM, previous)
        _stop(proc)
        runtime.cleanup()


def _plain_id(view_id: object) -> str:
    """A view's id as lowercase hex without dashes, however the viewer or the blueprint spells it."""
    return str(view_id).rsplit("/", 1)[-1].replace("-", "").lower()


def _views_under(blueprint: dict, path: str) -> set[str]:
    """The ids of every view inside the container or view at ``path`` of a blueprint's entries."""
    entry = blueprint.get(path, {})
    if "ContainerBlueprint" not in entry:
        return {_plain_id(path)} if path.startswith("/view/") else set()
    found: set[str] = set()
    for child in entry["ContainerBlueprint"].get("contents", []):
        if isinstance(child, str):
            found |= _views_under(blueprint, child)
    return found


def _tab_pages(client: object):
    """Show each page of the main tabs in turn, yielding its name and the ids of the views it hides.

    A layout without tabs is one page that hides nothing.
    """
    info = client.get_blueprint()
    blueprint = info.blueprint if hasattr(info, "blueprint") else {}
    tabs = [(path, entry["ContainerBlueprint"]) for path, entry in blueprint.items()
            if "ContainerBlueprint" in entry and entry["ContainerBlueprint"].get("container_kind") == "Tabs"]
    # The dashboard's tab per action dimension ("maps"), else the layout's largest tabs (a study per tab).
    tabs.sort(key=lambda item: (item[1].get("display_name") != "maps", -len(item[1].get("contents", []))))
    # Pages are paths of views or containers; a single page (an explanation alone) is nothing to switch.
    pages = [] if not tabs else [page for page in tabs[0][1].get("contents", [])
                                 if isinstance(page, str) and page.startswith(("/view/", "/container/"))]
    if len(pages) < 2:
        yield "", set()
        return
    path, tab = tabs[0]
    on_page = {page: _views_under(blueprint, page) for page in pages}
    for page in pages:
        changed = {**blueprint, path: {"ContainerBlueprint": {**tab, "active_tab": page}}}
        client.set_blueprint(changed, store_id=getattr(info, "store_id", None))
        name = blueprint.get(page, {}).get("ContainerBlueprint", {}).get("display_name", page)
        yield str(name), set().union(*(views for other, views in on_page.items() if other != page))


def _stop(proc: subprocess.Popen) -> None:
    """Stop the viewer's whole process group, whether or not it is still there."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=10)
            break
        except subprocess.TimeoutExpired:
            continue


def image_stats(path: str | Path) -> dict[str, float]:
    """Width, height, mean, standard deviation and number of distinct colours of a PNG."""
    from PIL import Image  # Pillow comes with rerun-sdk

    pixels = np.asarray(Image.open(path).convert("RGB"))
    flat = pixels.reshape(-1, 3)
    return {
        "width": pixels.shape[1], "height": pixels.shape[0], "mean": float(pixels.mean()),
        "std": float(pixels.std()), "colours": int(len(np.unique(flat, axis=0))),
    }
