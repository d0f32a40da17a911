"""Writing a file whole or not at all, with the permissions the user's umask gives.

Every file gpc writes goes to a temporary file of its own beside the target (two processes writing the same
path never share one), is flushed to the disk, and is renamed over the target: a reader, a crash or a second
signal sees the old file or the new one, never half of one. A path that is a symbolic link is written through
it (the link stays; its target is replaced).
"""

from __future__ import annotations

import os
import stat
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "new_file_mode"]

_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    with _UMASK_LOCK:  # reading the umask means setting it: never from two threads at once
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def new_file_mode(path: Path) -> int:
    """The permission bits a file written at ``path`` gets: an existing file's own, else 0o666 less the umask."""
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except OSError:
        return 0o666 & ~_umask()


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None] | bytes | str) -> Path:
    """Write ``path`` whole or not at all; returns ``path``.

    Args:
        path: the file.
        write: its content (bytes, or text written as UTF-8), or a function that writes it to a binary file.

    Raises:
        OSError: the file could not be written (a full disk, the file-size limit); the old file is untouched
            and no temporary file is left.
    """
    path = Path(path)
    target = Path(os.path.realpath(path))
    mode = new_file_mode(target)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(write):
                write(fh)
            else:
                fh.write(write.encode("utf-8") if isinstance(write, str) else write)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)  # mkstemp's 0o600, or an existing file's wider bits, would ignore what the user set
        tmp.replace(target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _sync_folder(target.parent)
    return path


def _sync_folder(folder: Path) -> None:
    """Make a rename durable (the folder's entry), where the platform allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
