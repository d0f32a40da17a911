"""A person on the keyboard as the teacher (pynput's global listener), and the oracle-plus-person mix.

The key map is declarative and validated, like the ``keys_to_action`` of Gymnasium's ``play``: a mapping
from key names to (action dimension, ±1). Everything that turns pressed keys into feedback is a pure
function, testable without an X server; only ``KeyboardTeacher`` touches pynput, and it imports it lazily
(pynput needs an X server even to be imported).

Holding a key keeps correcting at a steady rate (``correction_hz``); the keyboard's auto-repeat is ignored
because pressed keys are tracked as a set. A tap shorter than one step still counts once. Space pauses and
resumes, Backspace ends the episode, Escape ends the session.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpc.protocols import Action, Feedback, SessionControl

__all__ = [
    "CONTROL_KEYS",
    "START_MODES",
    "EpisodeStart",
    "KeyMap",
    "KeyboardTeacher",
    "KeyboardUnavailable",
    "MixedTeacher",
    "PersonTeacher",
    "default_keymap",
    "describe_keymap",
    "feedback_from_keys",
    "key_name",
    "load_keymap",
    "parse_keymap",
]

CONTROL_KEYS = {"space": "pause / resume", "backspace": "end the episode", "esc": "end the session"}

# Keys a map may use: pynput's special keys by name, and single printable characters.
_SPECIAL = {
    "left", "right", "up", "down", "page_up", "page_down", "home", "end", "insert", "delete", "enter", "tab",
    "shift", "shift_r", "ctrl", "ctrl_r", "alt", "alt_r", *(f"f{i}" for i in range(1, 13)),
}
_DEFAULT_PAIRS = [("right", "left"), ("up", "down"), ("d", "a"), ("w", "s"), ("l", "j"), ("i", "k")]


START_MODES = ("now", "paused", "countdown")


class EpisodeStart:
    """How a person's episode begins: at once, held paused until Space, or after a short countdown.

    A first-time teacher needs a moment to find the keys before the agent moves (an untaught lander crashes
    about a second into its episode), and a pause between episodes to breathe.

    Args:
        mode: "now", "paused" (the episode waits for Space) or "countdown" (it starts after ``countdown``
            seconds, counted down on ``stream``).
        countdown: the countdown's length in seconds.
        stream: where the prompts go (stderr by default).
        first: the mode of a run's first episode (default ``mode``); ``gpc teach`` starts its first episode at
            once and pauses between the others.

    Attributes:
        label: put before every prompt (e.g. "run 3 of 8 · "), set by whoever runs the session.
        episodes: the run's episode count, for "episode 2 of 5" (0: not said).
    """

    def __init__(self, mode: str = "now", countdown: float = 3.0, stream=None, first: str | None = None) -> None:
        for name, value in (("mode", mode), ("first", first if first is not None else mode)):
            if value not in START_MODES:
                raise ValueError(f"the episode start {name} must be one of {', '.join(START_MODES)}, got {value!r}")
        if not countdown >= 0:
            raise ValueError(f"the countdown must be ≥ 0 seconds, got {countdown}")
        self.mode = mode
        self.first = first if first is not None else mode
        self.countdown = float(countdown)
        self.stream = stream
        self.label = ""
        self.episodes = 0
        self._episode = 0

    def new_run(self, label: str = "", episodes: int = 0) -> None:
        """A new run begins: count its episodes from 1 again."""
        self.label, self.episodes, self._episode = label, int(episodes), 0

    def begin(self, control: SessionControl, resume: str = "Space") -> None:
        """Called from a teacher's ``reset``: hold the episode or count down, as the mode says.

        Args:
            control: the teacher's session control.
            resume: what the person presses to go on (a gamepad's "Start").
        """
        self._episode += 1
        mode = self.first if self._episode == 1 else self.mode
        if mode == "now":
            return
        of = f" of {self.episodes}" if self.episodes else ""
        what = f"{self.label}episode {self._episode}{of}"
        stream = self.stream or sys.stderr
        if mode == "paused":
            control.paused = True
            stream.write(f"\n{what}: press {resume} when ready\n")
            stream.flush()
            return
        stream.write(f"\n{what} starts in")
        remaining = self.countdown
        while remaining > 0 and not control.end_session:
            stream.write(f" {remaining:.0f}…" if remaining >= 1 else "")
            stream.flush()
            time.sleep(min(1.0, remaining))
            remaining -= 1.0
        stream.write(" go\n")
        stream.flush()


class KeyboardUnavailable(RuntimeError):
    """pynput cannot listen: there is no X server (or no permission to read the keyboard)."""


@dataclass(frozen=True)
class KeyMap:
    """Key names → (action dimension, sign), with a description per dimension for the person.

    Attributes:
        bindings: key name → (dimension, +1 or −1).
        action_dim: the number of action dimensions the map is for.
        meanings: key name → what pressing it means, in words ("push the cart right").
    """

    bindings: Mapping[str, tuple[int, int]]
    action_dim: int
    meanings: Mapping[str, str]



def parse_binding(what: str, value: object, action_dim: int) -> tuple[int, int]:
    """One ``[dimension, sign]`` of a key or pad map, checked: ``what`` names the control in the message."""
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
        raise ValueError(f"{what}: expected [dimension, sign] with two integers, got {value!r}")
    dim, sign = value
    if not 0 <= dim < action_dim:
        raise ValueError(f"{what}: dimension {dim} does not exist (the action has {action_dim})")
    if sign not in (-1, 1):
        raise ValueError(f"{what}: the sign must be +1 (more) or -1 (less), got {sign}")
    return dim, sign

def parse_keymap(mapping: Mapping[str, object], action_dim: int, meanings: Mapping[str, str] | None = None) -> KeyMap:
    """Validate a user's key map: ``{"left": [0, -1], "right": [0, 1], ...}``.

    Raises:
        ValueError: naming the offending key and saying what was expected.
    """
    if not isinstance(mapping, Mapping) or not mapping:
        raise ValueError(f"a key map must be a non-empty table of key = [dimension, sign], got {mapping!r}")
    bindings: dict[str, tuple[int, int]] = {}
    for raw_key, value in mapping.items():
        key = str(raw_key).lower()
        if key in CONTROL_KEYS:
            raise ValueError(f"key {key!r} is reserved ({CONTROL_KEYS[key]}); choose another key")
        if key not in _SPECIAL and not (len(key) == 1 and key.isprintable() and not key.isspace()):
            raise ValueError(
                f"unknown key {raw_key!r}: use a single character or one of {', '.join(sorted(_SPECIAL))}"
            )
        if key in bindings:
            raise ValueError(f"key {raw_key!r} is bound twice")
        bindings[key] = parse_binding(f"key {raw_key!r}", value, action_dim)
    words = dict(meanings or {})
    for key, (dim, sign) in bindings.items():
        words.setdefault(key, f"{'more' if sign > 0 else 'less'} of action {dim}")
    return KeyMap(bindings=bindings, action_dim=action_dim, meanings=words)


def load_keymap(path: str | Path, action_dim: int) -> KeyMap:
    """Read a key map from a TOML or JSON file (a table ``key = [dimension, sign]``)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such key-map file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text (byte {exc.start}); save the key map as UTF-8") from None
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: not valid {'JSON' if path.suffix.lower() == '.json' else 'TOML'} ({exc})") from exc
    try:
        return parse_keymap(data, action_dim)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def default_keymap(env_name: str, action_dim: int) -> KeyMap:
    """The map whose arrows mean what the picture suggests.

    - Pendulum: Left/Right push the top of the pendulum left/right. Positive torque raises θ, and with
      θ = 0 upright and the bob at x = −sin θ in gymnasium's picture, that moves the top to the left: Left = +1.
    - Cart-Pole: Left/Right push the cart left/right (force = 10·a).
    - Lunar Lander: Up/Down = more/less main engine; Left/Right move the lander left/right. A positive
      lateral action fires the engine that pushes the lander to +x (measured: x-velocity after 20 steps
      0.77 with +1, 0.58 with 0, 0.38 with −1), so Right = +1.
    - Any other Box env: Right/Left for dimension 0, Up/Down for 1, then D/A, W/S, L/J, I/K.
    """
    if env_name == "pendulum":
        return parse_keymap({"left": [0, 1], "right": [0, -1]}, action_dim,
                            {"left": "push the top to the left (counter-clockwise torque)",
                             "right": "push the top to the right (clockwise torque)"})
    if env_name == "cartpole":
        return parse_keymap({"left": [0, -1], "right": [0, 1]}, action_dim,
                            {"left": "push the cart left", "right": "push the cart right"})
    if env_name == "lunarlander":
        return parse_keymap({"up": [0, 1], "down": [0, -1], "left": [1, -1], "right": [1, 1]}, action_dim,
                            {"up": "more main engine", "down": "less main engine",
                             "left": "move left (lateral engine)", "right": "move right (lateral engine)"})
    if action_dim > len(_DEFAULT_PAIRS):
        raise ValueError(f"no default key map for {action_dim} action dimensions: pass one with --keys FILE")
    mapping = {}
    for dim in range(action_dim):
        plus, minus = _DEFAULT_PAIRS[dim]
        mapping[plus], mapping[minus] = [dim, 1], [dim, -1]
    return parse_keymap(mapping, action_dim)


def describe_keymap(keymap: KeyMap) -> str:
    """The map as lines for the terminal and the dashboard."""
    lines = [f"  {key:>10s}  {keymap.meanings[key]}" for key in keymap.bindings]
    lines += [f"  {key:>10s}  {what}" for key, what in CONTROL_KEYS.items()]
    return "\n".join(lines)


def feedback_from_keys(keymap: KeyMap, keys: set[str] | frozenset[str]) -> np.ndarray:
    """H ∈ {-1, 0, +1}ᵏ from the keys that count now; opposite keys of one dimension cancel."""
    h = np.zeros(keymap.action_dim, dtype=int)
    for key in keys:
        if key in keymap.bindings:
            dim, sign = keymap.bindings[key]
            h[dim] += sign
    return np.clip(h, -1, 1)


def key_name(key: object) -> str | None:
    """Pynput's ``Key.left`` → "left", ``KeyCode(char="a")`` → "a"; None for keys without a name."""
    char = getattr(key, "char", None)
    if char:
        return str(char).lower()
    name = getattr(key, "name", None)
    return str(name).lower() if name else None


class PersonTeacher:
    """What a person at the keyboard or in a terminal shares.

    The key map, the session control, how episodes start, and the presses not yet given as feedback.

    Args:
        keymap: what each key means.
        start: how each episode begins (default: at once).
        taps: the container the pending presses are kept in (a set where repeats count once, a list where each
            press counts).
    """

    def __init__(self, keymap: KeyMap, start: EpisodeStart | None = None, taps: set | list | None = None) -> None:
        self.keymap = keymap
        self.control = SessionControl()
        self.start = start or EpisodeStart()
        self.presses = 0
        self._lock = threading.Lock()
        self._taps = set() if taps is None else taps

    def reset(self, seed: int | None = None) -> None:
        """A new episode: it starts as ``start`` says (the loop clears the episode-end request itself)."""
        self.clear()
        self.start.begin(self.control)

    def clear(self) -> None:
        """Forget pending presses (e.g. keys typed into a questionnaire between runs)."""
        with self._lock:
            self._taps.clear()
            self._forget()

    def _forget(self) -> None:
        """What else a teacher forgets with its pending presses (called with the lock held)."""

    def _pressed(self, name: str) -> bool:
        """A new press (with the lock held): a correction key, or Space / Backspace / Escape; False for others."""
        self.presses += 1
        if name in self.keymap.bindings:
            if not self.control.paused:  # keys pressed during a pause correct nothing
                if isinstance(self._taps, set):
                    self._taps.add(name)
                else:
                    self._taps.append(name)
        elif name == "space":
            self.control.paused = not self.control.paused
        elif name == "backspace":
            self.control.end_episode = True
        elif name == "esc":
            self.control.end_session = True
        else:
            return False
        return True


class KeyboardTeacher(PersonTeacher):
    """Corrections from a person pressing keys, heard by pynput's global listener.

    Args:
        keymap: what each key means.
        correction_hz: how often a held key corrects (per second).
        clock: the time source (for tests).
        listen: start pynput's listener (False for tests that feed ``press``/``release`` directly).
        start: how each episode begins (``EpisodeStart``; default: at once).

    Attributes:
        control: Space toggles ``control.paused``, Backspace sets ``end_episode`` and Escape ``end_session``.
            Keys pressed while paused do not correct (the person cannot see what they would correct).
    """

    def __init__(self, keymap: KeyMap, correction_hz: float = 10.0, clock=time.monotonic, listen: bool = True,
                 start: EpisodeStart | None = None) -> None:
        if not correction_hz > 0 or not np.isfinite(correction_hz):
            raise ValueError(f"correction_hz must be positive, got {correction_hz}")
        super().__init__(keymap, start, set())
        self.period = 1.0 / correction_hz
        self._clock = clock
        self._held: set[str] = set()
        self._by_vk: dict[int, str] = {}
        self._last_given: dict[int, float] = {}
        self._listener = None
        if listen:
            self._listener = _start_listener(self.press, self.release)

    # pynput's callbacks (called on the listener's thread) -----------------------------------------
    def press(self, key: object) -> None:
        """A key went down; repeats of a key already held are ignored."""
        name = key if isinstance(key, str) else key_name(key)
        if name is None:
            return
        with self._lock:
            vk = getattr(key, "vk", None)
            if vk is not None:
                self._by_vk[vk] = name  # released under the name it was pressed with (Shift may change it)
            if name in self._held:
                return  # the keyboard's auto-repeat
            self._held.add(name)
            self._pressed(name)

    def release(self, key: object) -> None:
        """A key went up."""
        name = key if isinstance(key, str) else key_name(key)
        with self._lock:
            vk = getattr(key, "vk", None)
            if vk is not None and vk in self._by_vk:
                name = self._by_vk.pop(vk)
            self._held.discard(name)

    # the Teacher protocol ------------------------------------------------------------------------
    def _forget(self) -> None:
        self._last_given.clear()  # a held key's beat starts anew

    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        """Feedback from the keys: a fresh press at once, a held key every ``1 / correction_hz`` seconds."""
        now = self._clock()
        with self._lock:
            taps, self._taps = self._taps, set()
            held = set(self._held)
        h = feedback_from_keys(self.keymap, taps | held)
        fresh = feedback_from_keys(self.keymap, taps)
        for dim in np.flatnonzero(h):
            last = self._last_given.get(int(dim), -np.inf)
            if fresh[dim] == 0 and now - last < self.period:
                h[dim] = 0  # held: wait for the next beat
            else:
                self._last_given[int(dim)] = now
        return Feedback(h, tuple("person" if v else "" for v in h.tolist()))

    def close(self) -> None:
        """Stop listening."""
        if self._listener is not None:
            self._listener.stop()
            self._listener = None


class MixedTeacher:
    """An oracle teaches and a person may override it; each ``Feedback`` says who gave each dimension's.

    Args:
        oracle: the simulated teacher.
        person: the keyboard (or terminal) teacher; where it gives feedback, it wins. Its keys steer the session.
    """

    def __init__(self, oracle: object, person: object) -> None:
        self.oracle = oracle
        self.person = person
        self.control = person.control

    def reset(self, seed: int | None = None) -> None:
        """Both teachers start an episode."""
        self.oracle.reset(seed)
        self.person.reset(seed)

    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        """The person's feedback where given, the oracle's elsewhere."""
        from_oracle = np.asarray(self.oracle.advise(state, action).h, dtype=int)
        from_person = self.person.advise(state, action).h
        h = np.where(from_person != 0, from_person, from_oracle)
        sources = tuple(
            "person" if p else ("oracle" if o else "") for p, o in zip(from_person, from_oracle, strict=True)
        )
        return Feedback(h, sources)

    def close(self) -> None:
        """Stop the person's listener."""
        self.person.close()


def _start_listener(on_press, on_release):
    """Start pynput's keyboard listener, or explain why it cannot run."""
    try:
        from pynput import keyboard
    except ImportError as exc:  # pynput raises ImportError when there is no X server to connect to
        display = os.environ.get("DISPLAY")
        where = f"the display {display} cannot be opened" if display else "there is no display (DISPLAY is not set)"
        raise KeyboardUnavailable(
            f"the keyboard teacher listens to the keys through the X display (pynput), and {where}: run in a "
            "desktop session, or use --teacher oracle"
        ) from exc
    listener = keyboard.Listener(on_press=on_press, on_release=on_release)
    listener.start()
    listener.wait()
    return listener
