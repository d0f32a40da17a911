"""A person teaching from a terminal: keys read from the controlling terminal, so teaching works over SSH.

pynput hears the keyboard only through an X display (not on Wayland, over SSH or in a plain console). A
terminal reports key presses as bytes on its input instead: the arrows as escape sequences (``ESC [ A`` …),
Space, Backspace (DEL or BS) and Escape as single bytes. Terminals report no key releases, so every press is
one correction; holding a key repeats it at the keyboard's auto-repeat rate. The key maps are those of
``teachers.keyboard`` (keys a terminal cannot report, such as Shift or Ctrl alone, are refused).

The terminal is put in cbreak mode (key at a time, no echo; Ctrl-C still interrupts) while the teacher
listens, and its settings are restored on every way out: ``close()``, the end of the process (``atexit``) and
``suspend()`` while the program asks questions in ordinary line mode.

``QueryCue`` is an observer that shows, on the terminal, when the learner asks for feedback (its
active-learning query probability c_a·σ_h + γ_c, eq. 9, is high), so a person can answer the learner's
questions as the paper's simulated teacher does (Sec. IV-A.2).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import select
import sys
import threading
import time
from collections.abc import Iterator
from typing import TextIO

import numpy as np

from gpc.loop import EpisodeRecord, Observer, StepEvent
from gpc.protocols import Action, Feedback
from teachers.keyboard import EpisodeStart, KeyMap, PersonTeacher, feedback_from_keys

__all__ = ["TERMINAL_KEYS", "QueryCue", "TerminalTeacher", "TerminalUnavailable", "decode_keys"]

# Escape sequences (xterm and VT100 application mode) → key names of teachers.keyboard.
_SEQUENCES = {
    "\x1b[A": "up", "\x1b[B": "down", "\x1b[C": "right", "\x1b[D": "left",
    "\x1bOA": "up", "\x1bOB": "down", "\x1bOC": "right", "\x1bOD": "left",
    "\x1b[H": "home", "\x1b[F": "end", "\x1bOH": "home", "\x1bOF": "end", "\x1b[1~": "home", "\x1b[4~": "end",
    "\x1b[2~": "insert", "\x1b[3~": "delete", "\x1b[5~": "page_up", "\x1b[6~": "page_down",
    "\x1bOP": "f1", "\x1bOQ": "f2", "\x1bOR": "f3", "\x1bOS": "f4", "\x1b[15~": "f5", "\x1b[17~": "f6",
    "\x1b[18~": "f7", "\x1b[19~": "f8", "\x1b[20~": "f9", "\x1b[21~": "f10", "\x1b[23~": "f11", "\x1b[24~": "f12",
}
_SINGLE = {" ": "space", "\x7f": "backspace", "\x08": "backspace", "\r": "enter", "\n": "enter", "\t": "tab"}
TERMINAL_KEYS = frozenset({*_SEQUENCES.values(), *_SINGLE.values(), "esc"})
"""The named keys a terminal can report (besides single printable characters)."""


class TerminalUnavailable(RuntimeError):
    """There is no controlling terminal to read keys from."""


def decode_keys(data: str, final: bool = True) -> tuple[list[str], str]:
    """Key names from what a terminal sent, and the unfinished tail of an escape sequence.

    Args:
        data: the characters read (decoded from the terminal's bytes).
        final: no more input is coming for now: a lone ESC at the end is the Escape key (else it is kept as
            the tail, as it may begin a sequence whose rest has not arrived yet).

    Returns:
        (names, tail): names such as "left", "a", "space", "esc", "ctrl-c"; unknown sequences are dropped.
    """
    names: list[str] = []
    i = 0
    while i < len(data):
        char = data[i]
        if char == "\x1b":
            rest = data[i:]
            match = next((seq for seq in _SEQUENCES if rest.startswith(seq)), None)
            if match is not None:
                names.append(_SEQUENCES[match])
                i += len(match)
                continue
            if len(rest) == 1 or (len(rest) == 2 and rest[1] in "[O") or (rest[1:2] == "[" and _open_csi(rest)):
                if not final:
                    return names, rest
                if len(rest) == 1:
                    names.append("esc")
                    return names, ""
            if len(rest) > 1 and rest[1] in "[O":  # an unknown sequence: skip to its final byte
                j = i + 2
                while j < len(data) and not ("@" <= data[j] <= "~"):
                    j += 1
                i = j + 1
                continue
            names.append("esc")  # ESC followed by something else: the Escape key, then that key
            i += 1
            continue
        if char == "\x03":
            names.append("ctrl-c")
        elif char in _SINGLE:
            names.append(_SINGLE[char])
        elif char.isprintable():
            names.append(char.lower())
        i += 1
    return names, ""


def _open_csi(rest: str) -> bool:
    """Whether ``rest`` is a CSI sequence whose final byte has not arrived."""
    return all(not ("@" <= c <= "~") for c in rest[2:])


class TerminalTeacher(PersonTeacher):
    """Corrections from a person pressing keys in a terminal (one correction per press).

    Args:
        keymap: what each key means (``teachers.keyboard.KeyMap``).
        tty: the terminal to read, a path (default: the controlling terminal, ``/dev/tty``) or an open file
            descriptor (tests pass a pseudo-terminal's).
        start: how each episode begins (``teachers.keyboard.EpisodeStart``).
        listen: read the terminal (False for tests that call ``press`` directly).

    Attributes:
        control: Space toggles ``control.paused``, Backspace sets ``end_episode``, Escape ``end_session``;
            Ctrl-C interrupts the process as it would in line mode.
        presses: how many keys were pressed.
    """

    def __init__(self, keymap: KeyMap, tty: str | int = "/dev/tty", start: EpisodeStart | None = None,
                 listen: bool = True) -> None:
        unreadable = sorted(key for key in keymap.bindings
                            if key not in TERMINAL_KEYS and not (len(key) == 1 and key.isprintable()))
        if unreadable:
            raise ValueError(f"a terminal cannot report the key(s) {', '.join(unreadable)} on their own: "
                             "bind letters, arrows or other named keys instead (--keys FILE)")
        super().__init__(keymap, start, [])
        self._fd: int | None = None
        self._owns_fd = False
        self._saved: list | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        if listen:
            self._open(tty)
            self._resume()
            atexit.register(self._restore)

    # input -------------------------------------------------------------------------------------
    def press(self, name: str) -> None:
        """A key was pressed (a terminal says nothing about releases)."""
        with self._lock:
            if not self._pressed(name) and name == "ctrl-c":
                import signal

                os.kill(os.getpid(), signal.SIGINT)

    def _open(self, tty: str | int) -> None:
        if isinstance(tty, int):
            self._fd = tty
            return
        try:
            self._fd = os.open(tty, os.O_RDONLY | os.O_NOCTTY)
        except OSError as exc:
            raise TerminalUnavailable(
                f"the terminal teacher reads keys from the controlling terminal and could not open {tty} "
                f"({exc.strerror}): run gpc in a terminal (over SSH: ssh -t), or use --teacher oracle"
            ) from exc
        self._owns_fd = True
        if not os.isatty(self._fd):
            os.close(self._fd)
            self._fd = None
            raise TerminalUnavailable(f"{tty} is not a terminal: run gpc in a terminal, or use --teacher oracle")

    def _resume(self) -> None:
        import termios
        import tty as tty_mode

        if self._fd is None or self._thread is not None:
            return
        self._saved = termios.tcgetattr(self._fd)
        tty_mode.setcbreak(self._fd, termios.TCSANOW)
        self._stop.clear()
        self._thread = threading.Thread(target=self._read, name="gpc-terminal-keys", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        import codecs

        decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")
        pending = ""
        while not self._stop.is_set():
            ready, _, _ = select.select([self._fd], [], [], 0.03)
            if not ready:
                if pending:  # a lone ESC with nothing after it within 30 ms is the Escape key
                    names, pending = decode_keys(pending, final=True)
                    for name in names:
                        self.press(name)
                continue
            try:
                chunk = os.read(self._fd, 1024)
            except OSError:
                return
            if not chunk:
                return
            names, pending = decode_keys(pending + decoder.decode(chunk), final=False)
            for name in names:
                self.press(name)

    def _restore(self) -> None:
        """Stop reading and give the terminal its settings back."""
        import termios

        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join(1.0)
        if self._saved is not None and self._fd is not None:
            with contextlib.suppress(OSError, termios.error):
                termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    @contextlib.contextmanager
    def suspend(self) -> Iterator[None]:
        """Give the terminal back in line mode for a while (e.g. for a questionnaire), then listen again."""
        self._restore()
        try:
            yield
        finally:
            if self._fd is not None:
                self._resume()
            self.clear()

    # the Teacher protocol --------------------------------------------------------------------------
    def advise(self, state: np.ndarray, action: Action) -> Feedback:
        """The presses since the last step, as one correction (opposite keys of one dimension cancel)."""
        with self._lock:
            taps, self._taps = self._taps, []
        h = feedback_from_keys(self.keymap, set(taps))
        return Feedback(h, tuple("person" if v else "" for v in h.tolist()))

    def close(self) -> None:
        """Stop listening and restore the terminal."""
        self._restore()
        if self._owns_fd and self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
        self._fd = None
        atexit.unregister(self._restore)


class QueryCue(Observer):
    """Shows on a terminal when the learner wants feedback: its query probability (eq. 9) is high.

    A line "feedback wanted" appears (optionally with the terminal's bell) when the largest query probability
    of the action reaches ``threshold`` and goes when it falls below; learners without the notion (NaN) never
    ask.

    Args:
        threshold: the query probability from which the cue shows.
        stream: the terminal to write to (stderr by default).
        bell: ring the terminal's bell when the cue appears.
        min_seconds: the shortest time the cue stays on or off, so that it does not flicker.
    """

    def __init__(self, threshold: float = 0.5, stream: TextIO | None = None, bell: bool = False,
                 min_seconds: float = 0.3) -> None:
        if not 0.0 < threshold <= 1.0:
            raise ValueError(f"the cue's threshold must be in (0, 1], got {threshold}")
        self.threshold = float(threshold)
        self.stream = stream or sys.stderr
        self.bell = bool(bell)
        self.min_seconds = float(min_seconds)
        self.shown = 0
        self._on = False
        self._changed = -np.inf

    def wanted(self, action: Action) -> bool:
        """Whether ``action``'s query probability asks for feedback."""
        q = np.asarray(action.query_probability, dtype=np.float64)
        return bool(q.size and np.isfinite(q).any() and np.nanmax(q) >= self.threshold)

    def on_step(self, event: StepEvent) -> None:
        """Switch the cue on or off."""
        on = self.wanted(event.action)
        now = time.monotonic()
        if on == self._on or now - self._changed < self.min_seconds:
            return
        self._on, self._changed = on, now
        if on:
            self.shown += 1
            self.stream.write(("\a" if self.bell else "") + "\r\033[K  >>> feedback wanted <<<")
        else:
            self.stream.write("\r\033[K")
        self.stream.flush()

    def on_episode_end(self, record: EpisodeRecord) -> None:
        """Clear the cue."""
        if self._on:
            self.stream.write("\r\033[K")
            self.stream.flush()
        self._on, self._changed = False, -np.inf
