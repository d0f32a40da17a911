"""Where a session's Rerun stream goes: a file, a native viewer, the web viewer, or several.

Rerun's example pattern: the entry point decides save / spawn / serve, and the logging code never knows.
The viewers run as ``rerun`` processes of their own (``ViewerProcess``): started before the session, so a busy
port or a missing display is one clear error before the first step; with their output kept off ``gpc``'s
(a pipe from ``gpc teach ... | tail`` ends with the session); and, for the web viewer, serving on after the
session until Ctrl-C. The stream itself is opened where the logging happens (the dashboard worker) from a
``viz.stream.Sinks`` that says where it goes.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote

__all__ = ["ViewerError", "ViewerProcess", "rerun_executable"]


SPAWN_SETTLE_SECONDS = 1.0
"""How long a spawned viewer must stay up after it listens to count as started."""


class ViewerError(RuntimeError):
    """A viewer that cannot start: a busy port, no display, or a ``rerun`` that exited at once."""


def rerun_executable() -> str:
    """The venv's own ``rerun``, which need not be on PATH when gpc runs as .venv/bin/gpc."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else "rerun"


def _port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError:
            return False
    return True


def _check_bind(host: str) -> None:
    """An address this machine can listen on (a name it resolves, an address of one of its interfaces)."""
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise ViewerError(f"--bind {host!r} is not an address or a host name this machine knows ({exc}): use "
                          "127.0.0.1 (this machine only) or 0.0.0.0 (every interface)") from None
    family, _, _, _, address = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((address[0], 0))
        except OSError as exc:
            raise ViewerError(f"--bind {host}: this machine has no such address ({exc.strerror or exc}): use "
                              "127.0.0.1 (this machine only), 0.0.0.0 (every interface) or one of its own") from None


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


class ViewerProcess:
    """A ``rerun`` viewer process for a session: the native viewer ("spawn") or the web viewer ("serve").

    Args:
        mode: "spawn" or "serve".
        bind: the address the viewer's servers listen on (127.0.0.1 keeps them on this machine).
        port: the gRPC port the stream goes to (and, for spawn, the native viewer listens on).
        web_port: the web viewer's HTTP port (serve).
        start_timeout: how long to wait for the viewer to listen.
        memory_limit: the viewer's memory limit (``viz.memory.parse_memory_limit``; None: ``default_memory_limit``).
    """

    def __init__(self, mode: str, bind: str = "127.0.0.1", port: int = 9876, web_port: int = 9090,
                 start_timeout: float = 20.0, memory_limit: str | None = None) -> None:
        if mode not in ("spawn", "serve"):
            raise ValueError(f"viewer mode must be spawn or serve, got {mode!r}")
        self.mode, self.bind, self.port, self.web_port = mode, bind, int(port), int(web_port)
        self.memory_limit = memory_limit
        self.start_timeout = float(start_timeout)
        self._process: subprocess.Popen | None = None

    @property
    def grpc_url(self) -> str:
        """Where the stream goes."""
        return f"rerun+http://127.0.0.1:{self.port}/proxy"

    @property
    def url(self) -> str | None:
        """The web viewer's address (serve), with the stream's address in it."""
        if self.mode != "serve":
            return None
        host = "127.0.0.1" if self.bind in ("0.0.0.0", "::", "127.0.0.1") else self.bind
        stream = quote(f"rerun+http://{host}:{self.port}/proxy", safe="")
        return f"http://{host}:{self.web_port}/?url={stream}"

    def start(self) -> ViewerProcess:
        """Start the viewer and wait until it listens; ``ViewerError`` says in one line why it cannot."""
        if self.mode == "spawn" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ViewerError("--viewer spawn opens a window and there is no display (DISPLAY is not set): use "
                              "--viewer serve and open the printed address in a browser, or --viewer none")
        ports = [("--port", self.port)] + ([("--web-port", self.web_port)] if self.mode == "serve" else [])
        host = self.bind
        _check_bind(host)
        for flag, port in ports:
            if not _port_free(host, port):
                raise ViewerError(f"port {port} on {host} is in use (another viewer or session?): pick a free "
                                  f"one with {flag} PORT")
        from viz.memory import viewer_memory_flags

        # Rerun's viewer keeps all it receives until its limit (by default 75 % of the machine's memory, which a
        # long Lunar Lander session with the learner and its worker beside it would not leave them).
        command = [rerun_executable(), "--port", str(self.port), "--bind", self.bind,
                   *viewer_memory_flags(self.mode, self.memory_limit)]
        if self.mode == "serve":
            command += ["--serve-web", "--web-viewer-port", str(self.web_port)]
        else:
            command += ["--hide-welcome-screen", "--expect-data-soon"]
        # Its own session and no share of gpc's stdout: a pipe from gpc ends when gpc does, and Ctrl-C in the
        # terminal reaches gpc, which decides when the viewer stops.
        self._process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.PIPE, start_new_session=True)
        deadline = time.monotonic() + self.start_timeout
        while not _listening(self.port):
            if self._process.poll() is not None:
                return self._died()
            if time.monotonic() > deadline:
                self.stop()
                raise ViewerError(f"the Rerun viewer did not listen on port {self.port} within "
                                  f"{self.start_timeout:g} s")
            time.sleep(0.05)
        if self.mode == "spawn":
            # The native viewer listens before it opens its window: one that cannot open it (a display that
            # is set but cannot be reached) exits a moment later.
            settle = time.monotonic() + SPAWN_SETTLE_SECONDS
            while time.monotonic() < settle:
                if self._process.poll() is not None:
                    return self._died()
                time.sleep(0.05)
        return self

    def _died(self) -> ViewerProcess:
        """Raise the ``ViewerError`` of a viewer that exited while starting: its own words, and what to do."""
        from viz.screenshots import last_words

        said = last_words((self._process.stderr.read() or b"").decode(errors="replace"))
        said = re.sub(r" at \S+\.rs:\d+(:\d+)?:", ":", said)  # the Rust source file that raised it says nothing
        advice = ""
        if self.mode == "spawn":
            display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            advice = (f"; if the display ({display}) cannot be opened (e.g. over SSH), use --viewer serve and "
                      "open the printed address in a browser, or --viewer none")
        raise ViewerError(f"the Rerun viewer exited at once (code {self._process.returncode})"
                          + (f": {said}" if said else "") + advice)

    def alive(self) -> bool:
        """Whether the viewer process still runs."""
        return self._process is not None and self._process.poll() is None

    def wait(self) -> None:
        """Block until the viewer exits (or KeyboardInterrupt).

        In short waits: a signal may be delivered to any thread of the process (Rerun's runtime has its own), and
        then it does not interrupt a blocking wait in the main thread, which runs Python's handler only when it
        returns. An unbounded wait could miss Ctrl-C for good.
        """
        while self._process is not None:
            try:
                self._process.wait(0.25)
                return
            except subprocess.TimeoutExpired:
                continue

    def stop(self) -> None:
        """Stop the viewer (terminate, then kill after 5 s)."""
        if self._process is None:
            return
        # The whole process group: the venv's `rerun` is a launcher whose viewer binary is its child.
        for sig, wait in ((signal.SIGTERM, 5), (signal.SIGKILL, 5)):
            try:
                os.killpg(self._process.pid, sig)
            except ProcessLookupError:
                break
            try:
                self._process.wait(wait)
                time.sleep(0.05)
            except subprocess.TimeoutExpired:
                continue
