"""The environment's frames for the dashboard, drawn cheaply where we can and by the env where we cannot.

Gymnasium draws Pendulum and Cart-Pole with pygame, then copies the surface into a transposed array: a few
milliseconds a frame, more than a whole step of the loop. For these two the dashboard draws the picture as
vector shapes instead (``Scene``: gymnasium's ``PendulumEnv.render`` and ``CartPoleEnv.render`` geometry and
colours, at half the size), computed from the observation alone and sent as columns of line strips, tens of
frames per message: about 0.05 ms a frame against 0.8 ms to draw and JPEG-encode one, the recording holds a few
dozen bytes per frame, and the worker need not step a copy of the env at all. Any other env is drawn by its
``render()`` and JPEG-encoded (``encode_jpeg``).
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from PIL import Image

__all__ = ["Scene", "encode_jpeg", "scene_for"]


def encode_jpeg(frame: np.ndarray, quality: int = 75) -> bytes:
    """An ``(H, W, 3)`` uint8 frame as JPEG bytes."""
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(frame)).save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()


class Scene:
    """An env drawn as shapes from its observations, queued and sent as columns (one row per frame).

    Args:
        size: the picture's (width, height) in its own units (pixels of gymnasium's picture at half size, y down).
        static: entity → archetype, logged once (the track, the pivot, the shapes' widths and colours).
        draw: observation, action → entity → a list of line strips (each ``(P, 2)``) for this frame.
    """

    def __init__(self, size: tuple[float, float], static: dict[str, Any],
                 draw: Callable[[np.ndarray, np.ndarray], dict[str, list[np.ndarray]]]) -> None:
        self.size = size
        self.static = static
        self._draw = draw
        self._rows: list[tuple[int, int, float, dict[str, list[np.ndarray]]]] = []

    def add(self, step: int, episode: int, wall: float, observation: np.ndarray, action: np.ndarray) -> None:
        """Queue the frame after ``action`` led to ``observation``."""
        self._rows.append((step, episode, wall, self._draw(observation, action)))

    def __len__(self) -> int:
        return len(self._rows)

    def flush(self, rec: Any, time_columns: Callable[..., list]) -> None:
        """Send the queued frames: one message per entity."""
        if not self._rows:
            return
        import rerun as rr

        steps, episodes, wall, shapes = zip(*self._rows, strict=True)
        self._rows = []
        indexes = time_columns(steps, episodes, wall)
        for entity in shapes[0]:
            strips = [strip for frame in shapes for strip in frame[entity]]
            lengths = [len(frame[entity]) for frame in shapes]
            # An entity's strips all have the same number of points: one (S, P, 2) array converts at once.
            batch = np.stack(strips) if strips else np.empty((0, 2, 2))
            columns = rr.LineStrips2D.columns(strips=batch).partition(lengths)
            rec.send_columns(entity, indexes=indexes, columns=columns)

    def log_static(self, rec: Any) -> None:
        """The parts that never move, and the moving parts' styles."""
        for entity, archetype in self.static.items():
            rec.log(entity, archetype, static=True)


def scene_for(env: Any) -> Scene | None:
    """The vector drawing of ``env`` if we have one (Pendulum, Cart-Pole), else None."""
    inner = getattr(env, "unwrapped", env)
    name = type(inner).__name__
    if name == "PendulumEnv":
        return _pendulum_scene(float(inner.max_torque))
    if name in ("ContinuousCartPoleEnv", "CartPoleEnv"):
        return _cartpole_scene(float(inner.x_threshold), float(inner.length))
    return None


def _pendulum_scene(max_torque: float, size: float = 250.0) -> Scene:
    import rerun as rr

    scale = size / 2.2
    c = size / 2.0
    radius = 0.35 * scale
    arc = np.linspace(0.0, 1.0, 16)

    def draw(observation: np.ndarray, action: np.ndarray) -> dict[str, list[np.ndarray]]:
        theta = math.atan2(float(observation[1]), float(observation[0]))  # observation: cos θ, sin θ, θ̇
        rod = np.array([(c, c), (c - scale * math.sin(theta), c - scale * math.cos(theta))])
        u = float(np.clip(action[0], -max_torque, max_torque))
        if abs(u) <= 1e-3:
            return {"env/scene/rod": [rod], "env/scene/torque": []}
        # The torque as an arc around the pivot, longer for more torque; positive torque turns θ up
        # (counter-clockwise on screen), as gymnasium draws it.
        extent = math.radians(150.0 * min(abs(u) / max_torque, 1.0))
        start = math.radians(-90.0) - theta
        angles = start - extent * arc if u > 0 else start + extent * arc
        return {"env/scene/rod": [rod],
                "env/scene/torque": [np.column_stack([c + radius * np.cos(angles), c + radius * np.sin(angles)])]}

    static = {
        "env/scene/rod": rr.LineStrips2D.from_fields(radii=[0.1 * scale], colors=[(204, 77, 77)],
                                                     draw_order=20.0),
        "env/scene/torque": rr.LineStrips2D.from_fields(radii=[1.5], colors=[(40, 40, 40)], draw_order=25.0),
        "env/scene/pivot": rr.Points2D([(c, c)], radii=[0.05 * scale], colors=[(0, 0, 0)], draw_order=30.0),
    }
    return Scene((size, size), static, draw)


def _cartpole_scene(x_threshold: float, length: float, width: float = 300.0, height: float = 200.0) -> Scene:
    import rerun as rr

    scale = width / (x_threshold * 2)
    pole_len, pole_w = scale * 2 * length, 5.0
    cart_w, cart_h = 25.0, 15.0
    track = height - 50.0

    def draw(observation: np.ndarray, action: np.ndarray) -> dict[str, list[np.ndarray]]:
        x, theta = float(observation[0]), float(observation[2])
        cx = x * scale + width / 2.0
        # A line as thick as the cart is tall draws the cart (its round caps stay within its width).
        cart = np.array([(cx - (cart_w - cart_h) / 2, track), (cx + (cart_w - cart_h) / 2, track)])
        axle = (cx, track - cart_h / 4)
        pole = np.array([axle, (axle[0] + pole_len * math.sin(theta), axle[1] - pole_len * math.cos(theta))])
        dot = np.array([axle, (axle[0] + 0.01, axle[1])])  # a strip this short is drawn as a dot of its radius
        return {"env/scene/cart": [cart], "env/scene/pole": [pole], "env/scene/axle": [dot]}

    static = {
        "env/scene/track": rr.LineStrips2D([[(0.0, track), (width, track)]], radii=[0.5], colors=[(0, 0, 0)],
                                           draw_order=5.0),
        "env/scene/cart": rr.LineStrips2D.from_fields(radii=[cart_h / 2], colors=[(0, 0, 0)], draw_order=10.0),
        "env/scene/pole": rr.LineStrips2D.from_fields(radii=[pole_w / 2], colors=[(202, 152, 101)],
                                                      draw_order=20.0),
        "env/scene/axle": rr.LineStrips2D.from_fields(radii=[pole_w / 2], colors=[(129, 132, 203)],
                                                      draw_order=30.0),
    }
    return Scene((width, height), static, draw)
