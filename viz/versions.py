"""Which Rerun made a recording, and how this one reads it.

Every ``.rrd`` stream starts with a header: the magic ``RRF2``, then the Rerun version that wrote it as four bytes
(major, minor, patch, suffix), then the encoding options (``re_log_encoding``'s ``StreamHeader``). Rerun promises
that a viewer opens the recordings of the previous minor version; older ones go through ``rerun rrd migrate``,
which rewrites a file in place and keeps a ``.backup.rrd`` beside it. ``readable`` gives the path to read: the
file itself when this Rerun reads it directly, or a migrated copy in a temporary folder (made once per process
and removed at exit), so that the original is never changed. ``Compatibility.note`` says in one line what was
done, for ``gpc inspect``.
"""

from __future__ import annotations

import atexit
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Compatibility", "MigrationError", "compatibility", "installed_version", "readable", "recording_version",
           "rerun_executable"]

_MAGIC = b"RRF2"


class MigrationError(RuntimeError):
    """A recording of an older Rerun that could not be migrated to this one."""


def installed_version() -> tuple[int, int, int]:
    """The version of the rerun-sdk in use, as (major, minor, patch)."""
    from importlib.metadata import version

    parts = (version("rerun-sdk").split("+")[0].split("-")[0].split(".") + ["0", "0"])[:3]
    return tuple(int(p) if p.isdigit() else 0 for p in parts)  # type: ignore[return-value]


def recording_version(path: str | Path) -> tuple[int, int, int] | None:
    """The Rerun version that wrote ``path`` (from its stream header), or None if it has no RRF2 header."""
    with Path(path).open("rb") as fh:
        head = fh.read(8)
    if len(head) < 8 or head[:4] != _MAGIC:
        return None
    major, minor, patch = head[4], head[5], head[6]
    return (major, minor, patch)


def _text(version: tuple[int, int, int]) -> str:
    return ".".join(str(v) for v in version)


@dataclass(frozen=True)
class Compatibility:
    """How a recording relates to the Rerun in use.

    Attributes:
        made_with: the version that wrote it (None: no readable header).
        reading_with: the version in use.
        action: "same" (this version wrote it), "as is" (another version this one reads directly: the previous
            minor one, or a newer one), or "migrate" (an older one: read through a migrated copy).
    """

    made_with: tuple[int, int, int] | None
    reading_with: tuple[int, int, int]
    action: str

    @property
    def note(self) -> str:
        """One line for a person: which Rerun made the recording and what was done about it ('' if the same)."""
        if self.made_with is None or self.action == "same":
            return ""
        made, now = _text(self.made_with), _text(self.reading_with)
        if self.action == "migrate":
            return (f"made with Rerun {made}, read with {now} through a migrated copy (the file is unchanged; "
                    "`rerun rrd migrate FILE` upgrades it)")
        if self.made_with[:2] > self.reading_with[:2]:
            return f"made with Rerun {made}, newer than this {now}: read as it is (if that fails, upgrade rerun-sdk)"
        return f"made with Rerun {made}, read as it is by {now}"

    def as_dict(self) -> dict:
        """The JSON-able form, for ``gpc inspect --json``."""
        return {"made_with": None if self.made_with is None else _text(self.made_with),
                "reading_with": _text(self.reading_with), "action": self.action, "note": self.note}


def compatibility(path: str | Path) -> Compatibility:
    """How the Rerun in use reads the recording at ``path``."""
    made, now = recording_version(path), installed_version()
    if made is None or made[:2] == now[:2]:
        action = "same"
    elif made[0] == now[0] and now[1] - made[1] >= 2 and made[0] == 0 and made[1] >= 23:
        action = "migrate"  # older than the previous minor version (0.23 began the migration tool)
    else:
        action = "as is"
    return Compatibility(made, now, action)


_COPIES: dict[tuple[str, int, int], Path] = {}
_FOLDER: list[tempfile.TemporaryDirectory] = []


def readable(path: str | Path, timeout: float = 600.0) -> tuple[Path, Compatibility]:
    """The file to read for ``path``: itself, or a migrated copy of it (see the module); and how it relates.

    Raises:
        MigrationError: an older recording that ``rerun rrd migrate`` could not migrate (its message is one
            line that says what to do).
    """
    path = Path(path)
    compat = compatibility(path)
    if compat.action != "migrate":
        return path, compat
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if key in _COPIES and _COPIES[key].is_file():
        return _COPIES[key], compat
    if not _FOLDER:
        _FOLDER.append(tempfile.TemporaryDirectory(prefix="gpc-migrated-"))
        atexit.register(_FOLDER[0].cleanup)
    folder = Path(tempfile.mkdtemp(dir=_FOLDER[0].name))
    copy = folder / path.name
    # The copy and the backup that `migrate` keeps of it: twice the file's size.
    free = shutil.disk_usage(folder).free
    if free < 2 * stat.st_size + (64 << 20):
        raise MigrationError(f"{path}: made with Rerun {_text(compat.made_with)}, and there is no room in "
                             f"{tempfile.gettempdir()} to migrate a copy for {_text(compat.reading_with)}: run "
                             f"`rerun rrd migrate {path}` (it keeps {path.stem}.backup.rrd)")
    shutil.copyfile(path, copy)
    try:
        run = subprocess.run([rerun_executable(), "rrd", "migrate", str(copy)], capture_output=True, text=True,
                             timeout=timeout)
        from viz.screenshots import last_words

        why = "" if run.returncode == 0 and copy.is_file() else last_words(run.stderr) or "no reason given"
    except (OSError, subprocess.TimeoutExpired) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if why:
        shutil.rmtree(folder, ignore_errors=True)
        raise MigrationError(f"{path}: made with Rerun {_text(compat.made_with)}, and `rerun rrd migrate` could not "
                             f"bring it to {_text(compat.reading_with)} ({why}); open it with rerun-sdk "
                             f"{compat.made_with[0]}.{compat.made_with[1]}")
    (folder / f"{copy.stem}.backup.rrd").unlink(missing_ok=True)
    _COPIES[key] = copy
    return copy, compat


def rerun_executable() -> str:
    """The venv's own ``rerun``, which need not be on PATH when gpc runs as .venv/bin/gpc."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else "rerun"
