"""How much memory a Rerun viewer that gpc starts may use, so that a long session cannot exhaust the machine.

Rerun's viewer keeps everything it has received; at its memory limit it drops the oldest data (``--memory-limit``).
The server of the web viewer (``--serve-web``) buffers the stream for viewers that connect late, with its own
limit (``--server-memory-limit``, 1 GiB unless told otherwise). Both take a size ("4GiB") or a share of the
machine ("25%"). ``default_memory_limit`` is a share of what this process may use, which in a container is
its cgroup's limit rather than the machine's RAM, as an absolute size: gpc's own learner and its dashboard
worker need the rest (a 3000/5000-point Lunar Lander session holds about 2 GB). ``viewer_memory_flags`` turns a
limit into the flags of the viewer process of each mode.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

__all__ = ["DEFAULT_SHARE", "available_memory", "cgroup_limit", "default_memory_limit", "parse_memory_limit",
           "viewer_memory_flags"]

DEFAULT_SHARE = 0.25
"""The share of the memory available to this process that a viewer gets unless told otherwise."""

_UNITS = {"": 1, "b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12,
          "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}
_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([a-zA-Z]*)\s*$")
_SHARE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*%\s*$")


def cgroup_limit(proc: Path = Path("/proc/self/cgroup"), root: Path = Path("/sys/fs/cgroup")) -> int | None:
    """This process's cgroup memory limit in bytes (v2 ``memory.max``, else v1), or None if there is none.

    Args:
        proc: the process's cgroup membership (``/proc/self/cgroup``).
        root: where the cgroup file system is mounted.
    """
    try:
        lines = proc.read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        _, controllers, group = (line.split(":", 2) + ["", ""])[:3]
        if controllers == "":  # cgroup v2: one unified hierarchy
            candidates = [root / group.lstrip("/") / "memory.max", root / "memory.max"]
        elif "memory" in controllers.split(","):
            candidates = [root / "memory" / group.lstrip("/") / "memory.limit_in_bytes",
                          root / "memory" / "memory.limit_in_bytes"]
        else:
            continue
        for candidate in candidates:
            try:
                text = candidate.read_text().strip()
            except OSError:
                continue
            if text.isdigit() and int(text) < 1 << 60:  # v1 writes a huge number for "no limit", v2 "max"
                return int(text)
    return None


def available_memory() -> int:
    """Bytes this process may use: the machine's RAM, or its cgroup's limit when that is lower."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    limit = cgroup_limit()
    return min(total, limit) if limit else total


def _format(size: int) -> str:
    """Bytes as a size Rerun parses, in whole MiB ("6144MiB")."""
    return f"{max(1, size >> 20)}MiB"


def _bytes(limit: str) -> int:
    """The bytes of a size such as "6144MiB" (a share has none: it is Rerun's to resolve)."""
    size = _SIZE.match(limit)
    if not size or size.group(2).lower() not in _UNITS:
        return 1 << 30
    return int(float(size.group(1)) * _UNITS[size.group(2).lower()])


def default_memory_limit(share: float = DEFAULT_SHARE) -> str:
    """``share`` of ``available_memory``, as a size for ``--memory-limit`` (e.g. "6144MiB" on a 24 GiB machine)."""
    return _format(int(available_memory() * share))


def parse_memory_limit(text: str) -> str:
    """A memory limit as a person writes it ("4GiB", "512MB", "25%") → the size Rerun is given.

    A share is taken of ``available_memory`` here (so that it follows a container's limit); a size is kept as
    it is, in MiB. Raises ``ValueError`` with one line that says what was expected.
    """
    share = _SHARE.match(text)
    if share:
        value = float(share.group(1))
        if not 0 < value <= 100:
            raise ValueError(f"a memory limit as a share must be over 0 % and at most 100 %, got {text!r}")
        return _format(int(available_memory() * value / 100))
    size = _SIZE.match(text)
    if not size or size.group(2).lower() not in _UNITS:
        raise ValueError(f"expected a memory limit such as 4GiB, 512MB or 25% (of this machine's memory), "
                         f"got {text!r}")
    value = int(float(size.group(1)) * _UNITS[size.group(2).lower()])
    if value < 64 << 20:
        raise ValueError(f"a viewer needs at least 64MiB, got {text!r}")
    return _format(value)


def viewer_memory_flags(mode: str, limit: str | None = None) -> list[str]:
    """The ``rerun`` flags that hold a viewer process of ``mode`` to ``limit`` (default: ``default_memory_limit``).

    Args:
        mode: "spawn" (the native viewer: the data it shows), "serve" (the web viewer's server: what it
            buffers for browsers that connect), or "headless" (the screenshot viewer: as spawn).
        limit: what ``parse_memory_limit`` returned, or None for the default.
    """
    limit = limit or default_memory_limit()
    if mode in ("spawn", "headless"):
        # The viewer's own gRPC server buffers what it receives as well: at most the same, and at most Rerun's
        # default for it.
        server = _format(min(_bytes(limit), 1 << 30))
        return ["--memory-limit", limit, "--server-memory-limit", server]
    if mode == "serve":
        return ["--server-memory-limit", limit]
    raise ValueError(f"viewer mode must be spawn, serve or headless, got {mode!r}")
