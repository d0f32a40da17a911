"""The environment's frames for the dashboard, drawn cheaply where we can and by the env where we cannot.

Gymnasium draws Pendulum and Cart-Pole with pygame, then copies the surface into a transposed array: a few
milliseconds a frame, more than a whole step of the loop. The dashboard worker draws these two itself from
the env's own state with Pillow, in the same geometry and colours (gymnasium's ``PendulumEnv.render`` and
``CartPoleEnv.render``) at half the size, in a tenth of the time; any other env is drawn by its ``render()``.
JPEG encoding is batched with the frames' logging (``RerunDashboard.log_frames``).
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

__all__ = ["encode_jpeg", "frame_source"]


def encode_jpeg(frame: np.ndarray, quality: int = 75) -> bytes:
    """An ``(H, W, 3)`` uint8 frame as JPEG bytes."""
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(frame)).save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()


def frame_source(env: Any) -> Callable[[], np.ndarray | None]:
    """A function that returns the env's current frame: our drawing where we have one, else ``env.render``."""
    inner = getattr(env, "unwrapped", env)
    name = type(inner).__name__
    if name == "PendulumEnv":
        return lambda: _pendulum(inner)
    if name in ("ContinuousCartPoleEnv", "CartPoleEnv"):
        return lambda: _cartpole(inner)
    return env.render


def _pendulum(env: Any, size: int = 250) -> np.ndarray | None:
    """Gymnasium's Pendulum picture: a red rod from a black pivot, θ = 0 upright, and the torque's arc."""
    if getattr(env, "state", None) is None:
        return None
    theta = float(env.state[0])
    scale = size / 2.2
    c = size / 2.0
    image = Image.new("RGB", (size, size), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    tip = (c - scale * math.sin(theta), c - scale * math.cos(theta))
    draw.line([(c, c), tip], fill=(204, 77, 77), width=max(1, round(0.2 * scale)))
    r = 0.1 * scale
    draw.ellipse([tip[0] - r, tip[1] - r, tip[0] + r, tip[1] + r], fill=(204, 77, 77))
    u = getattr(env, "last_u", None)
    if u is not None and abs(float(u)) > 1e-3:
        # The applied torque as an arc around the pivot, longer for more torque; positive torque turns θ up
        # (counter-clockwise on screen).
        extent = 150.0 * min(abs(float(u)) / float(env.max_torque), 1.0)
        start = -90.0 - math.degrees(theta)
        box = [c - 0.35 * scale, c - 0.35 * scale, c + 0.35 * scale, c + 0.35 * scale]
        a, b = (start - extent, start) if u > 0 else (start, start + extent)
        draw.arc(box, a, b, fill=(40, 40, 40), width=3)
    p = 0.05 * scale
    draw.ellipse([c - p, c - p, c + p, c + p], fill=(0, 0, 0))
    return np.asarray(image)


def _cartpole(env: Any, width: int = 300, height: int = 200) -> np.ndarray | None:
    """Gymnasium's Cart-Pole picture: the track, a black cart, a brown pole and a blue axle."""
    if getattr(env, "state", None) is None:
        return None
    x, _, theta, _ = (float(v) for v in env.state)
    scale = width / (env.x_threshold * 2)
    pole_len, pole_w = scale * 2 * env.length, 5.0
    cart_w, cart_h = 25.0, 15.0
    track = height - 50.0  # gymnasium's cart sits 100 px above the bottom of a 400-px screen
    image = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    draw.line([(0, track), (width, track)], fill=(0, 0, 0), width=1)
    cx = x * scale + width / 2.0
    draw.rectangle([cx - cart_w / 2, track - cart_h / 2, cx + cart_w / 2, track + cart_h / 2], fill=(0, 0, 0))
    axle = (cx, track - cart_h / 4)
    tip = (axle[0] + pole_len * math.sin(theta), axle[1] - pole_len * math.cos(theta))
    draw.line([axle, tip], fill=(202, 152, 101), width=round(pole_w))
    r = pole_w / 2
    draw.ellipse([axle[0] - r, axle[1] - r, axle[0] + r, axle[1] + r], fill=(129, 132, 203))
    return np.asarray(image)
