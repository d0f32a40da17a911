"""A person with a gamepad as the teacher: SDL's game-controller API through pygame-ce, with no window.

pygame-ce (which ``gymnasium[box2d]`` installs) bundles SDL, and SDL reads pads from ``/dev/input`` without a
display, so a pad plugged into the machine that runs the session teaches on Wayland, on a console and in an SSH
session to that machine. SDL knows most pads as *game
controllers*: whatever their make, their controls carry the Xbox layout's names (d-pad, left stick, A/B/X/Y,
Start, Back, Guide) through SDL's database of mappings. A pad SDL has no mapping for is read as a raw
joystick, with numbered buttons, hats and axes.

The pad map is declarative and validated like the keyboard's (``teachers.keyboard.KeyMap``): control names →
(action dimension, ±1), the buttons that steer the session, and the sticks' dead-zone. Each axis of a stick
counts on its own once it is past the dead-zone, so a diagonal corrects two dimensions at once (Lunar
Lander's main and lateral engines). A held control keeps correcting at a steady rate (``correction_hz``), as
a held key does, and a tap shorter than one step still counts once.

A thread pumps SDL's events (pygame's event queue needs SDL's video subsystem; its dummy driver opens no
window). A pad that is unplugged pauses the session, with one line to the person, and the session resumes
when a pad is back. If SDL is shut down under the teacher (a pygame environment's ``close()`` calls
``pygame.quit()``), the teacher starts SDL again and reopens the same pad without a word; ``pygame.quit()`` is
wrapped so that it waits for the thread and closes the pads first (see ``_guard_pygame_quit`` for why).
"""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import re
import sys
import threading
import time
import tomllib
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gpc.protocols import Action, Feedback
from teachers.keyboard import EpisodeStart, KeyMap, PersonTeacher, default_keymap, feedback_from_keys, parse_binding

__all__ = [
    "CONTROLLER_CONTROLS",
    "DEFAULT_DEAD_ZONE",
    "SDL_LOCK",
    "SESSION_ROLES",
    "GamepadTeacher",
    "GamepadUnavailable",
    "PadMap",
    "control_label",
    "default_padmap",
    "describe_padmap",
    "load_padmap",
    "parse_padmap",
]

SDL_LOCK = threading.RLock()
"""Held by a gamepad teacher whenever it calls SDL; hold it to call SDL yourself beside the teacher's thread."""


def _release_in_child() -> None:
    with contextlib.suppress(RuntimeError):  # the forking thread took it in ``before``: it is this thread now
        SDL_LOCK.release()


# A process forked while the teacher's thread is inside SDL (the dashboard's worker is forked at the session's
# start) would inherit SDL_LOCK and SDL's own locks held by a thread it does not have, and hang in the first
# pygame.quit() (a rendering env's close()): the fork waits for the thread to leave SDL.
os.register_at_fork(before=SDL_LOCK.acquire, after_in_parent=SDL_LOCK.release, after_in_child=_release_in_child)

SESSION_ROLES = {"pause": "pause / resume", "end_episode": "end the episode", "end_session": "end the session"}
DEFAULT_DEAD_ZONE = 0.5
_HYSTERESIS = 0.05  # a control past the dead-zone stays on until it falls this much below it: no flicker

# SDL_GameControllerButton and SDL_GameControllerAxis (SDL_gamecontroller.h; the values are SDL's ABI). Names are
# positions on the Xbox layout, as SDL's are: "a" is the bottom face button on every pad.
_BUTTONS = {
    "a": 0, "b": 1, "x": 2, "y": 3, "back": 4, "guide": 5, "start": 6, "left_stick_click": 7,
    "right_stick_click": 8, "left_shoulder": 9, "right_shoulder": 10, "dpad_up": 11, "dpad_down": 12,
    "dpad_left": 13, "dpad_right": 14, "misc": 15, "paddle1": 16, "paddle2": 17, "paddle3": 18, "paddle4": 19,
    "touchpad": 20,
}
# half-axes: name → (axis, direction); SDL's y axes grow downwards, triggers rest at 0.
_AXES = {
    "left_stick_left": (0, -1), "left_stick_right": (0, 1), "left_stick_up": (1, -1), "left_stick_down": (1, 1),
    "right_stick_left": (2, -1), "right_stick_right": (2, 1), "right_stick_up": (3, -1),
    "right_stick_down": (3, 1), "left_trigger": (4, 1), "right_trigger": (5, 1),
}
CONTROLLER_CONTROLS = frozenset(_BUTTONS) | frozenset(_AXES)
"""The controls a game controller has, by the names a pad map uses."""

# The names of SDL's mapping strings (what ``Controller.get_mapping()`` lists a pad as having).
_SDL_NAME = {
    **{name: name.replace("_", "") for name in ("a", "b", "x", "y", "back", "guide", "start", "left_shoulder",
                                                 "right_shoulder", "touchpad", "paddle1", "paddle2", "paddle3",
                                                 "paddle4")},
    "left_stick_click": "leftstick", "right_stick_click": "rightstick", "misc": "misc1",
    "dpad_up": "dpup", "dpad_down": "dpdown", "dpad_left": "dpleft", "dpad_right": "dpright",
    "left_trigger": "lefttrigger", "right_trigger": "righttrigger",
    **{name: f"{name.split('_')[0]}{'x' if name.endswith(('left', 'right')) else 'y'}"
       for name in _AXES if "stick" in name},
}
_RAW = re.compile(r"button(\d{1,2})|hat(\d)_(up|down|left|right)|axis(\d{1,2})_(minus|plus)")
_DEFAULT_SESSION = {
    "controller": {"pause": "start", "end_episode": "back", "end_session": "guide"},
    "joystick": {"pause": "button0", "end_episode": "button1", "end_session": "button2"},
}
# Any other task: action 0 on the d-pad and left stick's x, 1 on their y, then the right stick, the shoulders, the
# triggers (each pair: more, less).
_GENERIC = [
    (("dpad_right", "left_stick_right"), ("dpad_left", "left_stick_left")),
    (("dpad_up", "left_stick_up"), ("dpad_down", "left_stick_down")),
    (("right_stick_right",), ("right_stick_left",)),
    (("right_stick_up",), ("right_stick_down",)),
    (("right_shoulder",), ("left_shoulder",)),
    (("right_trigger",), ("left_trigger",)),
]
_ARROWS = {"left": ("dpad_left", "left_stick_left"), "right": ("dpad_right", "left_stick_right"),
           "up": ("dpad_up", "left_stick_up"), "down": ("dpad_down", "left_stick_down")}
_RAW_ARROWS = {"left": ("hat0_left", "axis0_minus"), "right": ("hat0_right", "axis0_plus"),
               "up": ("hat0_up", "axis1_minus"), "down": ("hat0_down", "axis1_plus")}


class GamepadUnavailable(RuntimeError):
    """No pad can teach: none is connected, none matches the one asked for, or none can be read with the map."""


@dataclass(frozen=True)
class PadMap(KeyMap):
    """A pad's controls → (action dimension, sign), the buttons that steer the session, and the dead-zone.

    Attributes:
        bindings: control name → (dimension, +1 or −1), e.g. ``"dpad_left": (0, 1)``.
        action_dim: the number of action dimensions the map is for.
        meanings: control name → what it means, in words.
        session: "pause", "end_episode", "end_session" → the control that does it ("" where none does).
        dead_zone: how far a stick or trigger must move (a fraction of its range, in (0, 1)) before it counts.
        joystick: the map to read a pad SDL has no game-controller mapping for (None: such a pad cannot teach).
    """

    session: Mapping[str, str] = field(default_factory=dict)
    dead_zone: float = DEFAULT_DEAD_ZONE
    joystick: PadMap | None = None

    @cached_property
    def reads(self) -> str:
        """How the map reads a pad: "controller" (SDL's game-controller names) or "joystick" (raw numbers)."""
        names = [*self.bindings, *filter(None, self.session.values())]
        return "joystick" if names and all(_RAW.fullmatch(n) for n in names) else "controller"

    @cached_property
    def controls(self) -> frozenset[str]:
        """Every control the map uses."""
        return frozenset(self.bindings) | frozenset(filter(None, self.session.values()))


def _kind(name: str) -> str | None:
    if name in CONTROLLER_CONTROLS:
        return "controller"
    return "joystick" if _RAW.fullmatch(name) else None


_VOCABULARY = ("a game controller's (dpad_left/right/up/down, left_stick_left/right/up/down, right_stick_…, "
               "a, b, x, y, left_shoulder, right_shoulder, left_trigger, right_trigger, back, start, guide, …) or a "
               "raw joystick's (button0, hat0_left, axis0_minus, axis1_plus, …)")


def parse_padmap(mapping: Mapping[str, object], action_dim: int, meanings: Mapping[str, str] | None = None,
                 joystick: PadMap | None = None) -> PadMap:
    """Validate a pad map: ``{"dpad_left": [0, -1], ..., "dead_zone": 0.4, "session": {"pause": "start"}}``.

    Controls are named either as a game controller's (``dpad_left``, ``left_stick_up``, ``a``, ``start``) or as a
    raw joystick's (``button3``, ``hat0_left``, ``axis1_minus``), not both. The session's buttons default to
    Start / Back / Guide (raw: button0 / button1 / button2); a role set to "" has no button.

    Raises:
        ValueError: naming the offending entry, what was expected and what arrived.
    """
    if not isinstance(mapping, Mapping):
        raise ValueError(f"a pad map must be a table of control = [dimension, sign], got {mapping!r}")
    bindings: dict[str, tuple[int, int]] = {}
    dead_zone = DEFAULT_DEAD_ZONE
    given_session: Mapping[str, object] = {}
    kinds: dict[str, str] = {}
    for raw_key, value in mapping.items():
        key = str(raw_key).lower()
        if key == "dead_zone":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < 1:
                raise ValueError(f"dead_zone: expected a fraction of the stick's range between 0 and 1 (e.g. 0.4), "
                                 f"got {value!r}")
            dead_zone = float(value)
            continue
        if key == "session":
            if not isinstance(value, Mapping):
                raise ValueError(f"session: expected a table such as {{pause = \"start\"}}, got {value!r}")
            unknown = sorted(set(map(str, value)) - set(SESSION_ROLES))
            if unknown:
                raise ValueError(f"session: unknown role {unknown[0]!r}: the roles are {', '.join(SESSION_ROLES)}")
            given_session = value
            continue
        kind = _kind(key)
        if kind is None:
            raise ValueError(f"unknown control {raw_key!r}: use {_VOCABULARY}")
        if key in bindings:
            raise ValueError(f"control {raw_key!r} is bound twice")
        bindings[key] = parse_binding(f"control {raw_key!r}", value, action_dim)
        kinds[key] = kind
    if not bindings:
        raise ValueError(f"a pad map must bind at least one control to [dimension, sign], got {dict(mapping)!r}")
    session: dict[str, str] = {}
    for role, control in given_session.items():
        if not isinstance(control, str):
            raise ValueError(f"session: {role} expected a control's name (or \"\" for none), got {control!r}")
        control = control.lower()
        if control and _kind(control) is None:
            raise ValueError(f"session: {role} = {control!r} is not a control: use {_VOCABULARY}")
        if control:
            kinds[control] = _kind(control)
        session[str(role)] = control
    if len(set(kinds.values())) > 1:
        named = {kind: next(n for n, k in kinds.items() if k == kind) for kind in kinds.values()}
        raise ValueError(f"a pad map names its controls either as a game controller's or as a raw joystick's, not "
                         f"both: {named['controller']!r} and {named['joystick']!r}")
    kind = next(iter(kinds.values()))
    for role, control in _DEFAULT_SESSION[kind].items():
        if role not in session:
            if control in bindings:
                raise ValueError(f"control {control!r} is the {SESSION_ROLES[role]} button unless the map says "
                                 f"otherwise: bind another control, or choose it in a [session] table "
                                 f"({role} = \"...\")")
            session[role] = control
    for role, control in session.items():
        if control in bindings:
            raise ValueError(f"control {control!r} cannot both correct and {SESSION_ROLES[role]}")
        others = [r for r, c in session.items() if c and c == control and r != role]
        if others:
            raise ValueError(f"control {control!r} cannot both {SESSION_ROLES[role]} and {SESSION_ROLES[others[0]]}")
    words = dict(meanings or {})
    for key, (dim, sign) in bindings.items():
        words.setdefault(key, f"{'more' if sign > 0 else 'less'} of action {dim}")
    return PadMap(bindings=bindings, action_dim=action_dim, meanings=words, session=session, dead_zone=dead_zone,
                  joystick=joystick)


def load_padmap(path: str | Path, action_dim: int) -> PadMap:
    """Read a pad map from a TOML (or JSON) file.

    The file holds ``control = [dimension, sign]`` lines, optionally a ``dead_zone`` and a ``[session]`` table.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such pad-map file")
    text = path.read_text(encoding="utf-8")
    json_file = path.suffix.lower() == ".json"
    try:
        data = json.loads(text) if json_file else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: not valid {'JSON' if json_file else 'TOML'} ({exc})") from exc
    try:
        return parse_padmap(data, action_dim)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def default_padmap(env_name: str, action_dim: int) -> PadMap:
    """The map whose d-pad and left stick mean what the keyboard's arrows mean (``default_keymap``).

    - Pendulum: left/right push the top of the pendulum left/right; Cart-Pole: they push the cart.
    - Lunar Lander: up/down = more/less main engine, left/right move the lander left/right; a diagonal of the
      stick does both.
    - Any other Box env: action 0 on the d-pad's and left stick's left/right, 1 on their up/down, then the right
      stick's x and y, the shoulders (right: more) and the triggers (right: more).

    Start pauses and resumes, Back ends the episode, Guide ends the session. The map carries its counterpart for a
    pad SDL knows only as a raw joystick (hat 0 and axes 0/1 for the d-pad and stick; buttons 0, 1, 2 for the
    session), for up to two action dimensions.
    """
    if env_name in ("pendulum", "cartpole", "lunarlander"):
        keys = default_keymap(env_name, action_dim)
        pad: dict[str, list[int]] = {}
        raw: dict[str, list[int]] = {}
        words: dict[str, str] = {}
        raw_words: dict[str, str] = {}
        for key, (dim, sign) in keys.bindings.items():
            for control in _ARROWS[key]:
                pad[control], words[control] = [dim, sign], keys.meanings[key]
            for control in _RAW_ARROWS[key]:
                raw[control], raw_words[control] = [dim, sign], keys.meanings[key]
        return parse_padmap(pad, action_dim, words, joystick=parse_padmap(raw, action_dim, raw_words))
    if action_dim > len(_GENERIC):
        raise ValueError(f"no default pad map for {action_dim} action dimensions: pass one with --pad-map FILE")
    pad, raw = {}, {}
    raw_arrows = [(("hat0_right", "axis0_plus"), ("hat0_left", "axis0_minus")),
                  (("hat0_up", "axis1_minus"), ("hat0_down", "axis1_plus"))]
    for dim in range(action_dim):
        for sign, controls in zip((1, -1), _GENERIC[dim], strict=True):
            pad.update({c: [dim, sign] for c in controls})
        if dim < len(raw_arrows):
            for sign, controls in zip((1, -1), raw_arrows[dim], strict=True):
                raw.update({c: [dim, sign] for c in controls})
    joystick = parse_padmap(raw, action_dim) if action_dim <= len(raw_arrows) else None
    return parse_padmap(pad, action_dim, joystick=joystick)


def control_label(name: str) -> str:
    """A control's name for people: "dpad_left" → "d-pad left", "a" → "A", "axis1_minus" → "axis 1 −"."""
    if name in ("a", "b", "x", "y"):
        return name.upper()
    if name in ("back", "start", "guide", "misc", "touchpad"):
        return name.capitalize()
    raw = _RAW.fullmatch(name)
    if raw:
        if raw.group(1) is not None:
            return f"button {raw.group(1)}"
        if raw.group(2) is not None:
            return f"hat {raw.group(2)} {raw.group(3)}"
        return f"axis {raw.group(4)} {'−' if raw.group(5) == 'minus' else '+'}"
    return name.replace("dpad_", "d-pad ").replace("_", " ")


def describe_padmap(padmap: PadMap, missing: frozenset[str] | set[str] = frozenset()) -> str:
    """The map as lines for the terminal and the dashboard; controls in ``missing`` are marked as absent."""

    def label(control: str) -> str:
        return control_label(control) + (" (not on this pad)" if control in missing else "")

    groups: dict[tuple[int, int], list[str]] = {}
    for control, binding in padmap.bindings.items():
        groups.setdefault(binding, []).append(control)
    lines = [f"  {' / '.join(map(label, controls)):>30s}  {padmap.meanings[controls[0]]}"
             for controls in groups.values()]
    lines += [f"  {label(padmap.session[role]) if padmap.session.get(role) else '(none)':>30s}  {what}"
              for role, what in SESSION_ROLES.items()]
    if any(_AXES.get(c) or (_RAW.fullmatch(c) and c.startswith("axis")) for c in padmap.bindings):
        lines.append(f"  {'':>30s}  (a stick counts past {padmap.dead_zone:.0%} of its range)")
    return "\n".join(lines)


@dataclass
class _Pad:
    """A pad opened through pygame, and what is known of it."""

    instance_id: int
    name: str
    guid: str
    is_controller: bool
    api: str  # how it is read: "game controller" or "joystick"
    joystick: Any
    controller: Any = None
    missing: frozenset[str] = frozenset()


class GamepadTeacher(PersonTeacher):
    """Corrections from a person on a gamepad, read through SDL's game-controller API (pygame-ce).

    Args:
        padmap: what each control means (``default_padmap``, ``load_padmap``). A pad SDL has no game-controller
            mapping for is read with ``padmap.joystick``.
        correction_hz: how often a held control corrects (per second).
        pad: which pad to use when several are connected: part of its name (any case) or its GUID; default
            the first game controller, else the first joystick the map can read.
        start: how each episode begins (``teachers.keyboard.EpisodeStart``; default: at once).
        stream: where the lines to the person go (stderr by default).
        clock: the time source (for tests).
        listen: pump SDL's events on a thread of its own (False: the caller calls ``poll()``, as tests do).
        poll_hz: how often the thread pumps SDL's events.

    Attributes:
        control: the pause button toggles ``control.paused``, end episode sets ``end_episode`` and end session
            ``end_session``; a pad that is unplugged sets ``paused`` until one is back. Controls pressed while
            paused do not correct.
        presses: how many controls were pressed (a stick: each time it went past the dead-zone).
        unplugged: how many times the pad was disconnected.
        pad_name, pad_guid, pad_api: the pad teaching (the last one, while none is connected); ``pad_api`` is
            "game controller" or "joystick".

    Raises:
        GamepadUnavailable: no pad is connected, none matches ``pad``, or none can be read with the map; or SDL
            cannot start.
    """

    def __init__(self, padmap: PadMap, correction_hz: float = 10.0, *, pad: str | None = None,
                 start: EpisodeStart | None = None, stream: TextIO | None = None, clock=time.monotonic,
                 listen: bool = True, poll_hz: float = 100.0) -> None:
        for what, value in (("correction_hz", correction_hz), ("poll_hz", poll_hz)):
            if not value > 0 or not np.isfinite(value):
                raise ValueError(f"{what} must be positive, got {value}")
        _check_padmap(padmap)
        self._requested = padmap
        self._pad: _Pad | None = None
        self._sdl_lock = SDL_LOCK
        super().__init__(padmap, start, set())
        self.period = 1.0 / correction_hz
        self.stream = stream
        self.unplugged = 0
        self.pad_name = self.pad_guid = self.pad_api = ""
        self._wanted = pad
        self._clock = clock
        self._held: set[str] = set()
        self._last_given: dict[int, float] = {}
        self._paused_for_pad = False
        self._sdl_lost = False
        self._reopen_quietly = False
        self._closed = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._interval = 1.0 / poll_hz
        import pygame

        with self._sdl_lock:
            _start_sdl()
            try:
                self._connect(initial=True)
            except pygame.error as exc:  # the pad went away while it was being opened
                raise GamepadUnavailable(f"the gamepad could not be opened ({exc}): connect it again") from exc
        _LIVE.add(self)
        if listen:
            self._thread = threading.Thread(target=self._run, name="gpc-gamepad", daemon=True)
            self._thread.start()
            atexit.register(self.close)  # runs before pygame's own exit handler shuts SDL down

    # the map ----------------------------------------------------------------------------------------
    @property
    def keymap(self) -> PadMap:
        """The map in use: the one given, or its ``joystick`` counterpart for a pad read as a raw joystick."""
        pad = self._pad
        if pad is not None and pad.api == "joystick" and self._requested.reads == "controller":
            return self._requested.joystick
        return self._requested

    @keymap.setter
    def keymap(self, padmap: PadMap) -> None:
        """Teach with another map (a study's next environment); the pad is reopened if the map reads it otherwise.

        Raises:
            ValueError: the pad that is connected cannot be read with ``padmap``.
        """
        _check_padmap(padmap)
        with self._sdl_lock:
            pad = self._pad
            if pad is None:
                self._requested = padmap
                return
            api = _api_for(padmap, pad.is_controller)
            if api is None:
                raise ValueError(f"the gamepad {pad.name!r} is not a game controller and the pad map names "
                                 f"game-controller controls: {_RAW_HINT}")
            self._requested = padmap
            if api != pad.api:
                self._close_pad()
                self._connect(initial=True)
            else:
                pad.missing = self._missing(pad)
                self._read_state(pad)

    def describe(self) -> str:
        """The map in use as lines for the person, the controls this pad lacks marked."""
        pad = self._pad
        return describe_padmap(self.keymap, pad.missing if pad is not None else frozenset())

    @property
    def connected(self) -> bool:
        """Whether a pad is connected now."""
        return self._pad is not None

    def pad_info(self) -> dict[str, str]:
        """The pad, for a session's header and recording: its name, GUID and how it is read."""
        return {"name": self.pad_name, "guid": self.pad_guid, "api": self.pad_api}

    def button_label(self, role: str) -> str:
        """The control that does ``role`` ("pause", "end_episode", "end_session") for prompts, e.g. "Start"."""
        control = self.keymap.session.get(role, "")
        return control_label(control) if control else "(no button)"

    # SDL's events ---------------------------------------------------------------------------------
    def poll(self) -> None:
        """Pump SDL's events once and act on the pad's (the thread calls it; so may a caller without one)."""
        import pygame

        with self._sdl_lock:
            if self._closed:
                return
            try:
                if self._sdl_lost or not _sdl_running():
                    self._restart_sdl()
                    return
                events = pygame.event.get(_event_types())
                for event in events:
                    self._handle(event)
            except pygame.error:  # SDL was shut down between two calls: start it again at the next poll
                self._sdl_lost = True

    def _handle(self, event: Any) -> None:
        import pygame

        pad = self._pad
        kind = event.type
        if kind == pygame.JOYDEVICEADDED:  # sent for every device, game controller or not
            if pad is None:
                if self._connect(initial=False):
                    self._came_back()
                else:
                    self._cannot_use(event.device_index)
            return
        if pad is None or getattr(event, "instance_id", None) != pad.instance_id:
            return
        if kind in (pygame.JOYDEVICEREMOVED, pygame.CONTROLLERDEVICEREMOVED):
            self._close_pad()
            self._lost(pad.name)
        elif pad.api == "game controller":
            if kind in (pygame.CONTROLLERBUTTONDOWN, pygame.CONTROLLERBUTTONUP):
                name = _BUTTON_NAMES.get(event.button)
                if name is not None:
                    self._set(name, kind == pygame.CONTROLLERBUTTONDOWN)
            elif kind == pygame.CONTROLLERAXISMOTION:
                self._axis(_CONTROLLER_AXIS_NAMES.get(event.axis, ()), event.value / 32767.0)
        elif kind in (pygame.JOYBUTTONDOWN, pygame.JOYBUTTONUP):
            self._set(f"button{event.button}", kind == pygame.JOYBUTTONDOWN)
        elif kind == pygame.JOYAXISMOTION:
            self._axis(((f"axis{event.axis}_minus", -1), (f"axis{event.axis}_plus", 1)), event.value)
        elif kind == pygame.JOYHATMOTION:
            self._hat(event.hat, event.value)

    def _axis(self, halves: tuple[tuple[str, int], ...], value: float) -> None:
        """An axis moved to ``value`` ∈ [-1, 1]: each half is on past the dead-zone (with a little hysteresis)."""
        zone = self.keymap.dead_zone
        for name, direction in halves:
            reach = value * direction
            self._set(name, reach >= zone or (name in self._held and reach >= zone - _HYSTERESIS))

    def _hat(self, hat: int, value: tuple[int, int]) -> None:
        x, y = value  # pygame's hats: y = +1 is up
        for direction, on in (("left", x < 0), ("right", x > 0), ("up", y > 0), ("down", y < 0)):
            self._set(f"hat{hat}_{direction}", on)

    def _set(self, name: str, on: bool) -> None:
        if name not in self.keymap.controls:
            return
        with self._lock:
            if on and name not in self._held:
                self._held.add(name)
                self._pressed(name)
            elif not on:
                self._held.discard(name)

    def _pressed(self, name: str) -> bool:
        """A control went down (with the lock held): a correction, or one of the session's buttons."""
        self.presses += 1
        keymap = self.keymap
        role = next((r for r, control in keymap.session.items() if control == name), None)
        if role == "pause":
            self.control.paused = not self.control.paused
            self._paused_for_pad = False
        elif role == "end_episode":
            self.control.end_episode = True
        elif role == "end_session":
            self.control.end_session = True
        elif name in keymap.bindings and not self.control.paused:
            self._taps.add(name)  # controls pressed during a pause correct nothing
        return True

    # the pad --------------------------------------------------------------------------------------
    def _connect(self, initial: bool) -> bool:
        """Open the pad to teach with; False (at the start: ``GamepadUnavailable``) if there is none."""
        import pygame
        from pygame._sdl2 import controller

        devices = _devices()
        wanted = self._wanted.lower() if self._wanted else None
        matching = [d for d in devices if wanted is None or wanted in d[1].lower() or wanted == d[2].lower()]
        usable = [d for d in matching if _api_for(self._requested, d[3]) is not None]
        usable.sort(key=lambda d: (d[2] != self.pad_guid, not d[3]))  # the same pad again, else controllers first
        if not usable:
            if initial:
                raise GamepadUnavailable(self._nothing_found(devices, matching))
            return False
        index, name, guid, is_controller = usable[0]
        api = _api_for(self._requested, is_controller)
        joystick = pygame.joystick.Joystick(index)
        pad = _Pad(instance_id=joystick.get_instance_id(), name=name, guid=guid, is_controller=is_controller,
                   api=api, joystick=joystick)
        if api == "game controller":
            pad.controller = controller.Controller(index)
            pad.name = pad.controller.name or name
        self._pad = pad
        self.pad_name, self.pad_guid, self.pad_api = pad.name, pad.guid, api
        pad.missing = self._missing(pad)
        self._read_state(pad)
        return True

    def _came_back(self) -> None:
        """A pad is connected again after one was lost: resume if the loss paused the session."""
        if self._paused_for_pad:
            self._paused_for_pad = False
            self.control.paused = False
            self._say(f"gpc: the gamepad {self.pad_name!r} is connected: resuming")
        else:
            self._say(f"gpc: the gamepad {self.pad_name!r} is connected (the session stays paused: press "
                      f"{self.button_label('pause')} to go on)")

    def _cannot_use(self, index: int) -> None:
        """A joystick was plugged in that cannot teach: say why, once."""
        import pygame

        try:
            name = pygame.joystick.Joystick(index).get_name()
        except pygame.error:  # gone again already
            return
        wanted = self._wanted
        why = (f"it is not the pad asked for ({wanted!r})" if wanted and wanted.lower() not in name.lower()
               else "it is a raw joystick and the pad map names game-controller controls (--pad-map FILE with a raw "
                    "joystick's names reads it)")
        self._say(f"gpc: {name!r} was connected, but {why}: the session stays paused")

    def _lost(self, name: str) -> None:
        """The pad was unplugged: pause (unless paused already) and say so once."""
        self.unplugged += 1
        with self._lock:
            self._held.clear()
            self._taps.clear()
        if not self.control.paused:
            self._paused_for_pad = True
            self.control.paused = True
        self._say(f"gpc: the gamepad {name!r} was disconnected: the session is paused until a pad is back")

    def _missing(self, pad: _Pad) -> frozenset[str]:
        """The map's controls this pad does not have."""
        controls = self.keymap.controls
        if pad.api == "game controller":
            have = set(pad.controller.get_mapping())
            return frozenset(c for c in controls if _SDL_NAME.get(c, c) not in have)
        counts = {"button": pad.joystick.get_numbuttons(), "hat": pad.joystick.get_numhats(),
                  "axis": pad.joystick.get_numaxes()}
        return frozenset(c for c in controls
                         if int(re.search(r"\d+", c).group(0)) >= counts[re.match(r"[a-z]+", c).group(0)])

    def _read_state(self, pad: _Pad) -> None:
        """What is held as the pad is opened counts as held, not as a fresh press (nothing toggles)."""
        held = set()
        zone = self.keymap.dead_zone
        for control in self.keymap.controls - pad.missing:
            if pad.api == "game controller":
                if control in _BUTTONS:
                    on = bool(pad.controller.get_button(_BUTTONS[control]))
                else:
                    axis, direction = _AXES[control]
                    on = pad.controller.get_axis(axis) / 32767.0 * direction >= zone
            else:
                raw = _RAW.fullmatch(control)
                if raw.group(1) is not None:
                    on = bool(pad.joystick.get_button(int(raw.group(1))))
                elif raw.group(2) is not None:
                    x, y = pad.joystick.get_hat(int(raw.group(2)))
                    on = {"left": x < 0, "right": x > 0, "up": y > 0, "down": y < 0}[raw.group(3)]
                else:
                    value = pad.joystick.get_axis(int(raw.group(4)))
                    on = value * (-1 if raw.group(5) == "minus" else 1) >= zone
            if on:
                held.add(control)
        with self._lock:
            self._held = held

    def _close_pad(self) -> None:
        import pygame

        pad, self._pad = self._pad, None
        if pad is None:
            return
        for device in (pad.controller, pad.joystick):
            if device is not None:
                with contextlib.suppress(pygame.error):  # SDL is down already: nothing is left to close
                    device.quit()

    def _before_sdl_quits(self) -> None:
        """``pygame.quit()`` is about to shut SDL down: close the pad while SDL is there to close it."""
        if self._pad is not None:
            self._close_pad()
            self._reopen_quietly = True
        self._sdl_lost = True

    def _restart_sdl(self) -> None:
        """SDL was shut down under the teacher: start it again and reopen the pad, quietly if it is still there."""
        import pygame
        from pygame._sdl2 import controller

        if self._pad is not None and not (pygame.joystick.get_init() and controller.get_init()):
            # SDL's joysticks went down without pygame.quit(): the pad's objects point into the freed SDL
            _STALE.append(self._pad)  # never collected, so never closed through a dangling pointer
            self._pad = None
            self._reopen_quietly = True
        try:
            _start_sdl()
        except GamepadUnavailable:
            return  # try again at the next poll
        self._sdl_lost = False
        if self._pad is not None:
            return  # only the video subsystem had gone (pygame.display.quit()): the pad is still open
        quietly, self._reopen_quietly = self._reopen_quietly, False
        found = self._connect(initial=False)
        if quietly and not found:
            self._lost(self.pad_name)
        elif found and not quietly:
            self._came_back()

    def _nothing_found(self, devices: list[tuple[int, str, str, bool]], matching: list) -> str:
        import pygame

        sdl = f"SDL {'.'.join(map(str, pygame.version.SDL))} (through pygame-ce {pygame.version.ver})"
        if not devices:
            wanted = f" (looking for {self._wanted!r})" if self._wanted else ""
            return (f"the gamepad teacher found no gamepad{wanted}: {sdl} sees no joystick{_input_devices()}; plug a "
                    "pad in (or pair it), or teach with --teacher keyboard or --teacher terminal")
        seen = "; ".join(f"{name!r} (GUID {guid}, {'a game controller' if ctl else 'a raw joystick'})"
                         for _index, name, guid, ctl in devices)
        if not matching:
            return (f"no gamepad matches {self._wanted!r}: {sdl} sees {seen}; name one of those by part of its name "
                    "or by its GUID")
        return f"{sdl} sees {seen}, but the pad map names game-controller controls: {_RAW_HINT}"

    # the Teacher protocol -------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """A new episode: it starts as ``start`` says, its prompt naming the pad's pause button."""
        self.clear()
        self.start.begin(self.control, resume=self.button_label("pause"))

    def _forget(self) -> None:
        self._last_given.clear()  # a held control's beat starts anew

    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        """Feedback from the pad: a fresh press at once, a held control every ``1 / correction_hz`` seconds."""
        now = self._clock()
        with self._lock:
            taps, self._taps = self._taps, set()
            held = set(self._held)
        keymap = self.keymap
        h = feedback_from_keys(keymap, taps | held)
        fresh = feedback_from_keys(keymap, taps)
        for dim in np.flatnonzero(h):
            last = self._last_given.get(int(dim), -np.inf)
            if fresh[dim] == 0 and now - last < self.period:
                h[dim] = 0  # held: wait for the next beat
            else:
                self._last_given[int(dim)] = now
        return Feedback(h, tuple("person" if v else "" for v in h.tolist()))

    def close(self) -> None:
        """Stop pumping SDL's events and let go of the pad (SDL stays up for whatever else uses it)."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join(2.0)
        with self._sdl_lock:
            if not self._closed:
                self._closed = True
                self._close_pad()
                _LIVE.discard(self)
        atexit.unregister(self.close)

    def __enter__(self) -> GamepadTeacher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        failed = ""
        while not self._stop.wait(self._interval):
            try:
                self.poll()
                failed = ""
            except Exception as exc:  # noqa: BLE001 - the person must hear of it; the thread tries again
                if str(exc) != failed:
                    failed = str(exc)
                    self.control.paused = True
                    self._say(f"gpc: the gamepad could not be read ({exc}): the session is paused")
                self._stop.wait(0.5)

    def _say(self, line: str) -> None:
        stream = self.stream or sys.stderr
        try:
            stream.write(f"\n{line}\n")
            stream.flush()
        except (OSError, ValueError):  # a reader that went away (a closed pipe) must not stop the teaching
            pass


def _check_padmap(padmap: object) -> None:
    if not isinstance(padmap, PadMap):
        raise TypeError(f"a gamepad teacher needs a PadMap (default_padmap, load_padmap), got {type(padmap).__name__}")


def _api_for(padmap: PadMap, is_controller: bool) -> str | None:
    """How ``padmap`` reads a pad that is (or is not) a game controller; None if it cannot."""
    if padmap.reads == "joystick":
        return "joystick"
    if is_controller:
        return "game controller"
    return "joystick" if padmap.joystick is not None else None


def _devices() -> list[tuple[int, str, str, bool]]:
    """Every joystick SDL sees: (device index, name, GUID, whether it is a game controller)."""
    import pygame
    from pygame._sdl2 import controller

    found = []
    for index in range(pygame.joystick.get_count()):
        joystick = pygame.joystick.Joystick(index)
        found.append((index, joystick.get_name(), joystick.get_guid(), bool(controller.is_controller(index))))
    return found


_LIVE: weakref.WeakSet[GamepadTeacher] = weakref.WeakSet()  # the teachers whose pads pygame.quit() must close first
_STALE: list[_Pad] = []
_RAW_HINT = ("write a pad map with a raw joystick's names (button0, hat0_left, axis0_minus, …) and pass it with "
             "--pad-map FILE, or give SDL a mapping for the pad (the SDL_GAMECONTROLLERCONFIG environment variable)")
_BUTTON_NAMES = {value: name for name, value in _BUTTONS.items()}
_CONTROLLER_AXIS_NAMES: dict[int, tuple[tuple[str, int], ...]] = {}
for _name, (_axis, _direction) in _AXES.items():
    _CONTROLLER_AXIS_NAMES[_axis] = (*_CONTROLLER_AXIS_NAMES.get(_axis, ()), (_name, _direction))


def _event_types() -> list[int]:
    """The events the teacher takes from pygame's queue: the joysticks' and game controllers', and no other."""
    import pygame

    return [pygame.JOYDEVICEADDED, pygame.JOYDEVICEREMOVED, pygame.JOYBUTTONDOWN, pygame.JOYBUTTONUP,
            pygame.JOYAXISMOTION, pygame.JOYHATMOTION, pygame.JOYBALLMOTION, pygame.CONTROLLERDEVICEADDED,
            pygame.CONTROLLERDEVICEREMOVED, pygame.CONTROLLERDEVICEREMAPPED, pygame.CONTROLLERBUTTONDOWN,
            pygame.CONTROLLERBUTTONUP, pygame.CONTROLLERAXISMOTION, pygame.CONTROLLERTOUCHPADDOWN,
            pygame.CONTROLLERTOUCHPADMOTION, pygame.CONTROLLERTOUCHPADUP, pygame.CONTROLLERSENSORUPDATE]


def _start_sdl() -> None:
    """SDL's joystick and game-controller subsystems, and the video subsystem pygame's events need.

    The dummy video driver opens no window and needs no display. Pads count while another window (the Rerun
    viewer) has the focus.
    """
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
    try:
        import pygame
        from pygame._sdl2 import controller
    except ImportError as exc:
        raise GamepadUnavailable(f"the gamepad teacher reads pads through pygame-ce's SDL, which cannot be imported "
                                 f"({exc}): pip install pygame-ce") from exc

    _guard_pygame_quit(pygame)
    try:
        if not pygame.display.get_init():
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
            pygame.display.init()
        pygame.joystick.init()
        controller.init()
    except pygame.error as exc:
        raise GamepadUnavailable(
            f"SDL could not start ({exc}) with SDL_VIDEODRIVER={os.environ.get('SDL_VIDEODRIVER', '')!r}: the "
            "gamepad teacher needs no display, so unset SDL_VIDEODRIVER or set it to dummy") from exc


def _guard_pygame_quit(pygame: Any) -> None:
    """Make ``pygame.quit()`` wait for the teachers' pump and let go of their pads first.

    ``pygame.quit()`` (which gymnasium's pygame renderers call on ``close()``) releases the GIL while SDL shuts
    down, so a thread pumping SDL's events at that moment would run inside SDL as it is torn down. And it leaves
    pygame's game-controller module out: its ``Controller`` objects keep pointers into the freed SDL (one used or
    garbage-collected after SDL starts again crashes the process), and where ``pygame.init()`` was not called,
    SDL's game-controller subsystem stays up while the joystick subsystem under it goes, so that controllers
    opened later never send an event. The wrapper closes the teachers' pads and that module first.
    """
    original = pygame.quit
    if getattr(original, "gpc_waits_for_the_gamepad", False):
        return

    def quit() -> None:
        from pygame._sdl2 import controller

        with SDL_LOCK:
            for teacher in list(_LIVE):
                teacher._before_sdl_quits()
            controller.quit()
            original()

    quit.__doc__ = original.__doc__
    quit.__wrapped__ = original
    quit.gpc_waits_for_the_gamepad = True
    pygame.quit = quit


def _sdl_running() -> bool:
    import pygame
    from pygame._sdl2 import controller

    return bool(pygame.display.get_init() and pygame.joystick.get_init() and controller.get_init())


def _input_devices() -> str:
    """Where SDL looks on Linux, and what it found there, as a clause for the message."""
    if not sys.platform.startswith("linux"):
        return ""
    folder = Path("/dev/input")
    if not folder.is_dir():
        return " (it reads /dev/input, which does not exist here)"
    events = sorted(folder.glob("event*"))
    readable = [p for p in events if os.access(p, os.R_OK)]
    if events and not readable:
        return (f" (it reads /dev/input/event*: {len(events)} devices there, none readable by this user; add "
                "yourself to the group that owns them, usually 'input')")
    return f" (it reads /dev/input/event*: {len(readable)} readable devices there, none a joystick)"
