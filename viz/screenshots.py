"""Screenshots of a recording as a person sees it, from Rerun's headless viewer.

The viewer renders through Vulkan; on a machine without a GPU, Debian's ``mesa-vulkan-drivers`` (lavapipe)
does it on the CPU. Used by ``gpc screenshot`` (the README's pictures) and by the tests.

Every page of every tab container is shown in turn (a view in a hidden tab cannot be captured), so every view
gets its picture: the whole viewer once per page, and each view as it sits in the dashboard, its title bar (or
the tab bar it is shown under) included. The viewer captures a view without its title; the view's picture is
found in the whole viewer's (it is the same pixels) and cut out from there together with the bar above it.
Each capture renders a whole frame (about a second on a CPU renderer), so a view that takes the place of one
already found (the same slot of the same layout on another tab page) is cut out where that one was.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from viz.memory import viewer_memory_flags
from viz.versions import MigrationError, readable, rerun_executable

__all__ = ["ScreenshotError", "capture", "image_stats", "last_words", "view_file_name"]

TITLE_BAR_POINTS = 30
"""The height of a view's title bar in Rerun 0.47 (in points), used when it cannot be measured in a picture."""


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


def _png(data: bytes) -> np.ndarray:
    from PIL import Image  # Pillow comes with rerun-sdk

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _save(pixels: np.ndarray, path: Path) -> None:
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(pixels)).save(path)


def _settled(client: Any, timeout: float = 12.0) -> bytes:
    """The whole viewer once two screenshots in a row are identical: toasts gone, plot bounds settled."""
    deadline = time.monotonic() + timeout
    previous = None
    while True:
        current = client.take_screenshot()
        if current == previous or time.monotonic() > deadline:
            return current
        previous = current
        time.sleep(0.2)


def view_file_name(title: str) -> str:
    """A file name for a view's title: "policy P(s) · main engine" → "policy-P-s-main-engine"."""
    for letter, name in (("σ", "sigma"), ("γ", "gamma"), ("θ", "theta")):
        title = title.replace(letter, name)
    slug = re.sub(r"[^0-9A-Za-z_]+", "-", title).strip("-")
    return slug or "view"


def locate(whole: np.ndarray, part: np.ndarray) -> tuple[int, int] | None:
    """Where ``part`` (h, w, 3) sits in ``whole`` (H, W, 3): its top-left (y, x), or None if it is not there.

    First exactly (a row of the part searched for as bytes, then the whole part compared), then as the least
    squared difference (through the FFT), accepted if the pixels differ by less than 2 of 255 on average.
    """
    h, w = part.shape[:2]
    height, width = whole.shape[:2]
    if h > height or w > width or h == 0 or w == 0:
        return None
    # The row with the most distinct colours: a plain background row would match almost anywhere.
    rows = range(0, h, max(1, h // 24))
    r = max(rows, key=lambda i: len(np.unique(part[i].reshape(-1, 3), axis=0)))
    needle = np.ascontiguousarray(part[r]).tobytes()
    for y in range(r, height - (h - r) + 1):
        haystack = np.ascontiguousarray(whole[y]).tobytes()
        at = haystack.find(needle)
        while at != -1:
            if at % 3 == 0 and at // 3 + w <= width:
                x = at // 3
                if np.array_equal(whole[y - r:y - r + h, x:x + w], part):
                    return y - r, x
            at = haystack.find(needle, at + 1)
    f, v = whole.mean(axis=2), part.mean(axis=2)
    shape = (height + h, width + w)
    corr = np.fft.irfft2(np.fft.rfft2(f, shape) * np.conj(np.fft.rfft2(v, shape)), shape)
    corr = corr[:height - h + 1, :width - w + 1]
    squares = np.pad((f ** 2).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    window = squares[h:, w:] - squares[:-h, w:] - squares[h:, :-w] + squares[:-h, :-w]
    y, x = np.unravel_index(np.argmin(window - 2 * corr), corr.shape)
    difference = np.abs(whole[y:y + h, x:x + w].astype(np.float64) - part).mean()
    return (int(y), int(x)) if difference < 2.0 else None


def _title_bar(whole: np.ndarray, y: int, x: int, default: int) -> int:
    """How many rows above a view's top (y, x) belong to its title bar: up to the line above it."""
    if y < 4 or x + 3 >= whole.shape[1]:
        return min(default, y)
    background = whole[y - 2, x + 3]
    top = y - 2
    while top > 0 and np.array_equal(whole[top - 1, x + 3], background):
        top -= 1
    height = y - top
    return height if 12 <= height <= 3 * default else min(default, y)


def capture(
    recording: str | Path,
    out_dir: str | Path,
    views: dict[str, str] | None = None,
    window_size: str = "1600x1000",
    timeline: str = "step",
    optional: bool = False,
    at: float = 1.0,
    progress: Callable[[str], None] | None = None,
    memory_limit: str | None = None,
) -> dict[str, Path]:
    """Open ``recording`` in a headless viewer and save PNGs of the whole viewer and of every view.

    ``dashboard.png`` is the layout as it opens; every other page of a tab container gets
    ``dashboard-<page>.png`` (a learner with several action dimensions: a tab of maps each; Lunar Lander's
    *slice*; a person's *your controls*). Each view is saved once, as ``<its title>.png``, title bar included.

    Args:
        recording: the ``.rrd`` file (one of an older Rerun is read through a migrated copy).
        out_dir: where the PNGs go.
        views: extra output names → a piece of a view's title (e.g. ``{"policy": "policy P(s)"}``), saved
            under those names too.
        window_size: the viewer's window, e.g. "1600x1000".
        timeline: the timeline the time cursor is set on.
        optional: skip named views that the recording does not have (instead of an error).
        at: where on the timeline, as a fraction of its length (1: its end).
        progress: called with a short line at each stage.
        memory_limit: the viewer's memory limit (``viz.memory.parse_memory_limit``; None: the default share).

    Returns:
        Output name → PNG path.
    """
    from rerun import Viewer

    say = progress or (lambda text: None)
    recording = Path(recording).resolve()
    try:
        source, compat = readable(recording)
    except MigrationError as exc:
        raise ScreenshotError(str(exc)) from exc
    if compat.note:
        say(compat.note)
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
        [rerun_executable(), "--headless", "--window-size", window_size, "--port", str(port), "--hide-welcome-screen",
         *viewer_memory_flags("headless", memory_limit)],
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
                client = Viewer.connect(f"rerun+http://127.0.0.1:{port}/relay")
                client.get_state()
            except Exception:
                if stopped:  # the signal's error, raised inside the client: not a viewer still starting
                    raise ScreenshotError("stopped by SIGTERM") from None
                client = None
                if time.monotonic() > deadline:
                    raise ScreenshotError("the headless Rerun viewer did not answer within 30 s") from None
                time.sleep(0.1)
        # Notices ("listening for gRPC connections", the window's size) would show in the pictures until they
        # time out. The headless viewer keeps no settings on disk: this one lasts as long as it does.
        with contextlib.suppress(RuntimeError, ValueError):
            client.set_settings({"show_notification_toasts": False})
        say(f"loading {recording.name}")
        client.open(str(source))
        deadline = time.monotonic() + 60
        while True:
            state = client.get_state()
            if not state.loading and any(r.timelines for r in state.recordings):
                break
            if time.monotonic() > deadline:
                raise ScreenshotError(f"the viewer did not finish loading {recording}")
            time.sleep(0.1)
        spans = [(t.start, t.end) for r in state.recordings for t in r.timelines
                 if t.name == timeline and t.start is not None and t.end is not None]
        if spans:
            start, end = min(a for a, _ in spans), max(b for _, b in spans)
            client.set_time(timeline, sequence=int(round(start + at * (end - start))), play_state="paused")
        titles = {_plain_id(v.view_id): str(v.name) for v in client.get_state().views}
        points_wide = int(window_size.lower().split("x")[0])
        saved: dict[str, Path] = {}
        done: set[str] = set()
        taken: set[str] = set()
        places: dict[tuple, tuple[int, int, int, int]] = {}  # a view's slot → (top, bottom, left, right)
        pages = _pages(client)
        slots = next(pages)
        for page, shown in pages:
            shot = _unique("dashboard" if not page else f"dashboard-{view_file_name(page)}", taken)
            saved[shot] = out_dir / f"{shot}.png"
            say(f"saving {saved[shot].name}")
            whole = _png(_settled(client))
            _save(whole, saved[shot])
            bar = round(TITLE_BAR_POINTS * whole.shape[1] / points_wide)  # pixels per point: 1 unless scaled
            for view_id in sorted(shown - done, key=lambda v: titles.get(v, v)):
                if view_id not in titles:
                    continue
                done.add(view_id)
                slot = slots.get(view_id)
                if slot not in places:
                    try:
                        part = _png(client.take_screenshot(view_id=view_id))
                    except (ConnectionError, RuntimeError):  # a view with nothing to draw: nothing to save
                        continue
                    at = locate(whole, part)
                    if at is None:  # not found in the whole viewer's picture: the view as the viewer gave it
                        name = _unique(view_file_name(titles[view_id]), taken)
                        _save(part, out_dir / f"{name}.png")
                        saved[name] = out_dir / f"{name}.png"
                        continue
                    (y, x), (h, w) = at, part.shape[:2]
                    places[slot] = (y - _title_bar(whole, y, x, bar), y + h, x, x + w)
                top, bottom, left, right = places[slot]
                name = _unique(view_file_name(titles[view_id]), taken)
                _save(whole[top:bottom, left:right], out_dir / f"{name}.png")
                saved[name] = out_dir / f"{name}.png"
        wanted = dict(views or {})
        missing = []
        for alias, piece in wanted.items():
            match = next((v for v in sorted(titles, key=titles.get) if piece in titles[v]
                          and view_file_name(titles[v]) in saved), None)
            if match is None:
                missing.append(piece)
                continue
            path = saved[view_file_name(titles[match])]
            if path.stem != alias:  # a name that is the view's own file name needs no copy
                shutil.copyfile(path, out_dir / f"{alias}.png")
                saved[alias] = out_dir / f"{alias}.png"
        if missing and not optional:
            raise ScreenshotError(f"no view titled like {missing}; the views are {sorted(titles.values())}")
        return saved
    finally:
        signal.signal(signal.SIGTERM, previous)
        _stop(proc)
        runtime.cleanup()


def _unique(name: str, taken: set[str]) -> str:
    """``name``, or ``name-2``, ``name-3``… if it is taken; the result is taken from now on."""
    candidate, n = name, 2
    while candidate in taken:
        candidate, n = f"{name}-{n}", n + 1
    taken.add(candidate)
    return candidate


def _plain_id(view_id: object) -> str:
    """A view's id as lowercase hex without dashes, however the viewer or the blueprint spells it."""
    return str(view_id).rsplit("/", 1)[-1].replace("-", "").lower()


def _contents(entry: dict) -> list[str]:
    """A container's children (the viewer gives a single child as a string)."""
    contents = entry.get("contents", [])
    return [contents] if isinstance(contents, str) else [c for c in contents if isinstance(c, str)]


def _name(blueprint: dict, path: str) -> str:
    """What a tab page is called: its own name, else its first view's."""
    entry = blueprint.get(path, {})
    for kind in ("ContainerBlueprint", "ViewBlueprint"):
        name = entry.get(kind, {}).get("display_name")
        if name:
            return str(name)
    for child in _contents(entry.get("ContainerBlueprint", {})):
        name = _name(blueprint, child)
        if name:
            return name
    return ""


def _shown(blueprint: dict, path: str, active: dict[str, str]) -> set[str]:
    """The ids of the views on screen under ``path`` when each tab container shows its page in ``active``."""
    if path.startswith("/view/"):
        return {_plain_id(path)}
    entry = blueprint.get(path, {}).get("ContainerBlueprint")
    if entry is None or entry.get("visible") is False:
        return set()
    children = _contents(entry)
    if entry.get("container_kind") == "Tabs" and children:
        children = [active.get(path, children[0])]
    return set().union(*(_shown(blueprint, child, active) for child in children)) if children else set()


def _slots(blueprint: dict, path: str, slot: tuple = ()) -> dict[str, tuple]:
    """Every view under ``path`` → where it sits: the kinds, shares and child indices of its containers.

    The pages of a tab container share its place, so two views with the same slot take the same rectangle.
    """
    if path.startswith("/view/"):
        return {_plain_id(path): slot}
    entry = blueprint.get(path, {}).get("ContainerBlueprint", {})
    children = _contents(entry)
    kind = entry.get("container_kind")
    # Not the shares: the viewer fills them in for the containers it has laid out only.
    shape = (kind, len(children), entry.get("grid_columns"))
    out: dict[str, tuple] = {}
    for i, child in enumerate(children):
        out.update(_slots(blueprint, child, (*slot, ("Tabs",) if kind == "Tabs" else (*shape, i))))
    return out


def _pages(client: Any) -> Iterator[Any]:
    """Every view's slot (``_slots``), then each page of each tab container in turn.

    After the slots, each page is shown and yielded as (its name, '' for the layout as it opens; the views on
    screen), with every other tab container on its default page; the layout is left as it opened.
    """
    info = client.get_blueprint()
    blueprint = info.blueprint
    store = getattr(info, "store_id", None)
    root = blueprint.get("/viewport", {}).get("ViewportBlueprint", {}).get("root_container")
    root = f"/container/{root}" if root and not str(root).startswith("/") else root
    tabs = {path: entry["ContainerBlueprint"] for path, entry in blueprint.items()
            if entry.get("ContainerBlueprint", {}).get("container_kind") == "Tabs"}
    default = {path: tab.get("active_tab") or (_contents(tab) or [""])[0] for path, tab in tabs.items()}
    if root is None:  # no layout to walk: the whole viewer, as it is
        views = {_plain_id(p) for p in blueprint if p.startswith("/view/") and p.count("/") == 2}
        yield {view: (view,) for view in views}
        yield "", views
        return
    yield _slots(blueprint, root)
    yield "", _shown(blueprint, root, default)
    for path, tab in tabs.items():
        pages = [page for page in _contents(tab) if page != default[path]]
        if not pages or path not in _on_screen(blueprint, root, default):
            continue
        for page in pages:
            client.set_blueprint({path: {"ContainerBlueprint": {"active_tab": page}}}, store_id=store, mode="partial")
            yield _name(blueprint, page) or page, _shown(blueprint, root, {**default, path: page})
        client.set_blueprint({path: {"ContainerBlueprint": {"active_tab": default[path]}}}, store_id=store,
                             mode="partial")


def _on_screen(blueprint: dict, path: str, active: dict[str, str]) -> set[str]:
    """The containers on screen under ``path`` (itself included) when the tabs show their pages in ``active``."""
    entry = blueprint.get(path, {}).get("ContainerBlueprint")
    if entry is None or entry.get("visible") is False:
        return set()
    children = _contents(entry)
    if entry.get("container_kind") == "Tabs" and children:
        children = [active.get(path, children[0])]
    return {path}.union(*(_on_screen(blueprint, child, active) for child in children))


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
    from PIL import Image

    pixels = np.asarray(Image.open(path).convert("RGB"))
    flat = pixels.reshape(-1, 3)
    return {
        "width": pixels.shape[1], "height": pixels.shape[0], "mean": float(pixels.mean()),
        "std": float(pixels.std()), "colours": int(len(np.unique(flat, axis=0))),
    }
