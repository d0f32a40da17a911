"""SDL's virtual joysticks, driven through ctypes from the SDL that pygame-ce loads: gamepads without hardware.

``SDL_JoystickAttachVirtualEx`` (SDL ≥ 2.24) adds a joystick that SDL treats like any other: a virtual one of
type ``SDL_JOYSTICK_TYPE_GAMECONTROLLER`` is a game controller (SDL gives it a mapping of its own), one of any
other type is a raw joystick only. The test sets its buttons, axes and hats; SDL turns the changes into events
at the next event pump, as it does for a real pad.

The virtual joystick must be attached to the very SDL library pygame uses (a second copy of SDL has its own,
separate list of joysticks), so the library is found from pygame's side and then checked: its version is the
one pygame reports and its joystick subsystem is the one pygame initialised.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import sys
from pathlib import Path

SDL_INIT_JOYSTICK = 0x200
TYPE_GAMECONTROLLER = 1
TYPE_ARCADE_STICK = 6
# SDL_GameControllerButton / SDL_GameControllerAxis (SDL_gamecontroller.h)
BUTTONS = {"a": 0, "b": 1, "x": 2, "y": 3, "back": 4, "guide": 5, "start": 6, "left_stick_click": 7,
           "right_stick_click": 8, "left_shoulder": 9, "right_shoulder": 10, "dpad_up": 11, "dpad_down": 12,
           "dpad_left": 13, "dpad_right": 14}
AXES = {"leftx": 0, "lefty": 1, "rightx": 2, "righty": 3, "lefttrigger": 4, "righttrigger": 5}
HAT = {"centred": 0, "up": 1, "right": 2, "down": 4, "left": 8}


class _Version(ctypes.Structure):
    _fields_ = [("major", ctypes.c_uint8), ("minor", ctypes.c_uint8), ("patch", ctypes.c_uint8)]


class _VirtualJoystickDesc(ctypes.Structure):
    """SDL_VirtualJoystickDesc (SDL_joystick.h, SDL_VIRTUAL_JOYSTICK_DESC_VERSION 1)."""

    _fields_ = [
        ("version", ctypes.c_uint16), ("type", ctypes.c_uint16), ("naxes", ctypes.c_uint16),
        ("nbuttons", ctypes.c_uint16), ("nhats", ctypes.c_uint16), ("vendor_id", ctypes.c_uint16),
        ("product_id", ctypes.c_uint16), ("padding", ctypes.c_uint16), ("button_mask", ctypes.c_uint32),
        ("axis_mask", ctypes.c_uint32), ("name", ctypes.c_char_p), ("userdata", ctypes.c_void_p),
        ("Update", ctypes.c_void_p), ("SetPlayerIndex", ctypes.c_void_p), ("Rumble", ctypes.c_void_p),
        ("RumbleTriggers", ctypes.c_void_p), ("SetLED", ctypes.c_void_p), ("SendEffect", ctypes.c_void_p),
    ]


def _candidates() -> list[tuple[str, str]]:
    """Where pygame's SDL may be found, most trustworthy first, as (how, path) pairs."""
    import pygame.base

    found = [("pygame's own extension module (its SDL is among the libraries it links)", pygame.base.__file__)]
    maps = Path("/proc/self/maps")
    if maps.exists():  # the SDL library this process has loaded
        for line in maps.read_text().splitlines():
            path = line.split(maxsplit=5)[-1] if len(line.split()) >= 6 else ""
            if "libSDL2-2" in Path(path).name or Path(path).name.startswith("libSDL2-2.0"):
                found.append(("the SDL library loaded in this process", path))
    try:
        from importlib.metadata import files

        for file in files("pygame-ce") or ():
            name = Path(str(file)).name
            if name.startswith(("libSDL2-2", "libSDL2-2.0", "SDL2.dll", "libSDL2.dylib", "libSDL2-2.0.0.dylib")):
                found.append(("the pygame-ce wheel's bundled libraries", str(file.locate())))
    except Exception:  # noqa: BLE001 - metadata is a convenience; the checks below decide
        pass
    system = ctypes.util.find_library("SDL2")
    if system:
        found.append(("the system's SDL", system))
    return found


def load_sdl() -> tuple[ctypes.CDLL | None, str]:
    """pygame's SDL through ctypes, checked to be the same library; (None, why not) where it cannot be found.

    pygame's joystick subsystem must be initialised first (the check compares it).
    """
    import pygame

    tried = []
    for how, path in _candidates():
        try:
            lib = ctypes.CDLL(path)
            attach = lib.SDL_JoystickAttachVirtualEx
        except (OSError, AttributeError) as exc:
            tried.append(f"{how} ({path}): {exc}")
            continue
        version = _Version()
        lib.SDL_GetVersion(ctypes.byref(version))
        lib.SDL_WasInit.restype = ctypes.c_uint32
        same = (version.major, version.minor, version.patch) == tuple(pygame.version.SDL)
        if not same or not lib.SDL_WasInit(SDL_INIT_JOYSTICK):
            tried.append(f"{how} ({path}): SDL {version.major}.{version.minor}.{version.patch}, not the instance "
                         f"pygame uses (SDL {pygame.version.SDL})")
            continue
        del attach
        _declare(lib)
        return lib, how
    return None, "pygame-ce's SDL was not found: " + "; ".join(tried)


def _declare(lib: ctypes.CDLL) -> None:
    lib.SDL_JoystickAttachVirtualEx.argtypes = [ctypes.POINTER(_VirtualJoystickDesc)]
    lib.SDL_JoystickAttachVirtualEx.restype = ctypes.c_int
    lib.SDL_JoystickDetachVirtual.argtypes = [ctypes.c_int]
    lib.SDL_JoystickOpen.argtypes = [ctypes.c_int]
    lib.SDL_JoystickOpen.restype = ctypes.c_void_p
    lib.SDL_JoystickClose.argtypes = [ctypes.c_void_p]
    lib.SDL_JoystickInstanceID.argtypes = [ctypes.c_void_p]
    lib.SDL_JoystickGetDeviceInstanceID.argtypes = [ctypes.c_int]
    lib.SDL_JoystickSetVirtualButton.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint8]
    lib.SDL_JoystickSetVirtualAxis.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int16]
    lib.SDL_JoystickSetVirtualHat.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint8]
    lib.SDL_GetError.restype = ctypes.c_char_p


class VirtualPad:
    """One virtual joystick: a game controller (``controller=True``) or a raw joystick with a hat.

    Args:
        sdl: pygame's SDL (``load_sdl``).
        name: the name SDL reports for it.
        controller: a game controller (SDL maps its 15 buttons and 6 axes) or a raw arcade stick.
        buttons: for a game controller, which of ``BUTTONS`` it has (default: all).
        product_id: part of its GUID, so that two pads differ.
        lock: held around every call into SDL (ctypes lets go of the GIL; a teacher's thread may be in SDL).
    """

    def __init__(self, sdl: ctypes.CDLL, name: str = "gpc test pad", controller: bool = True,
                 buttons: tuple[str, ...] | None = None, product_id: int = 0x0029, lock=None) -> None:
        self.sdl = sdl
        self.lock = lock if lock is not None else contextlib.nullcontext()
        self.name = name
        self.controller = controller
        wanted = tuple(BUTTONS) if buttons is None else buttons
        self._desc = _VirtualJoystickDesc(
            version=1, type=TYPE_GAMECONTROLLER if controller else TYPE_ARCADE_STICK, naxes=6,
            nbuttons=15 if controller else 8, nhats=0 if controller else 1, vendor_id=0x1209,
            product_id=product_id,
            button_mask=sum(1 << BUTTONS[b] for b in wanted) if controller else 0,
            axis_mask=(1 << 6) - 1 if controller else 0, name=name.encode())
        self.handle = None
        self.instance_id = -1
        self.attach()

    def attach(self) -> None:
        """Plug the pad in (again)."""
        with self.lock:
            self._attach()

    def _attach(self) -> None:
        index = self.sdl.SDL_JoystickAttachVirtualEx(ctypes.byref(self._desc))
        if index < 0:
            raise RuntimeError(f"SDL_JoystickAttachVirtualEx failed: {self.sdl.SDL_GetError().decode()}")
        self.handle = self.sdl.SDL_JoystickOpen(index)
        if not self.handle:
            raise RuntimeError(f"SDL_JoystickOpen failed: {self.sdl.SDL_GetError().decode()}")
        self.instance_id = self.sdl.SDL_JoystickInstanceID(self.handle)

    def detach(self) -> None:
        """Pull the pad out."""
        if self.handle is None:
            return
        with self.lock:
            for index in range(self.sdl.SDL_NumJoysticks()):
                if self.sdl.SDL_JoystickGetDeviceInstanceID(index) == self.instance_id:
                    self.sdl.SDL_JoystickClose(self.handle)
                    self.sdl.SDL_JoystickDetachVirtual(index)
                    break
        self.handle = None

    def forget(self) -> None:
        """SDL was shut down (``pygame.quit()``), which removed the pad: drop the stale handle."""
        self.handle = None

    def present(self) -> bool:
        """Whether SDL still has the pad (shutting SDL down removes virtual pads)."""
        with self.lock:
            if not self.sdl.SDL_WasInit(SDL_INIT_JOYSTICK):
                return False
            return any(self.sdl.SDL_JoystickGetDeviceInstanceID(i) == self.instance_id
                       for i in range(self.sdl.SDL_NumJoysticks()))

    def replug_if_gone(self) -> bool:
        """Plug the pad in again if SDL was shut down since (as a real pad is found again); True if it was."""
        import pygame

        with self.lock:
            if self.present():
                return False
            self.forget()
            pygame.joystick.init()
            self.attach()
            return True

    def button(self, name: str, down: bool) -> None:
        """Press (``down``) or release a game controller's button, or a raw joystick's button by number."""
        index = BUTTONS[name] if self.controller else int(name.removeprefix("button"))
        with self.lock:
            self._check(self.sdl.SDL_JoystickSetVirtualButton(self.handle, index, int(down)))

    def axis(self, axis: str | int, value: float) -> None:
        """Move an axis to ``value`` in [-1, 1] (a trigger: [0, 1])."""
        index = AXES[axis] if isinstance(axis, str) else axis
        raw = round(max(-1.0, min(1.0, value)) * 32767)
        with self.lock:
            self._check(self.sdl.SDL_JoystickSetVirtualAxis(self.handle, index, raw))

    def hat(self, *directions: str) -> None:
        """Set the raw joystick's hat, e.g. ``hat("up", "left")``; none: centred."""
        with self.lock:
            self._check(self.sdl.SDL_JoystickSetVirtualHat(self.handle, 0, sum(HAT[d] for d in directions)))

    def _check(self, result: int) -> None:
        if result < 0:
            raise RuntimeError(f"SDL refused a virtual input: {self.sdl.SDL_GetError().decode()}")


HEADLESS = {"SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy", "PYGAME_HIDE_SUPPORT_PROMPT": "1"}
"""No window and no audio, what a CI machine has (where not set otherwise)."""


def headless_environment() -> None:
    """Set ``HEADLESS`` where the environment does not say otherwise."""
    for name, value in HEADLESS.items():
        os.environ.setdefault(name, value)


if __name__ == "__main__":  # a quick look: where pygame's SDL is
    headless_environment()
    import pygame

    pygame.joystick.init()
    lib, how = load_sdl()
    print(how, file=sys.stderr)
