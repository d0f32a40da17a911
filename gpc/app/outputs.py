"""What a command writes, made safe: checked before work starts, locked, written whole, never overwritten silently.

One layer for every command that writes (teach, evaluate, replay, screenshot, reproduce, study run and report,
tune, export): ``Outputs`` checks each file or folder before the command does any work, so that a fault is one
line and exit code 2 before anything was computed or taught:

- a file where a folder should be (the output's folder, or one of its parents), or a folder where the file
  should be;
- writable, by trying (a probe file in its folder: permission bits say nothing when the user is root, and a
  read-only mount or an immutable folder says so only when written to);
- not an existing file unless ``--overwrite`` (or, for a policy, the file ``--policy-in`` read: continuing a
  policy in place is what its owner asked for); a folder of results is resumed by the command that made it;
- room for what the command will write: the free space of its file system and the process's file-size limit;
- no other live gpc process writing it: an exclusive ``flock`` on a hidden ``.NAME.lock`` beside the *resolved*
  path (a symbolic link names its target's lock), and on the file itself where it exists or is written in
  place (a hard link is the same inode, so it finds the same lock). The kernel releases a lock when its process
  dies, even by SIGKILL, so a stale lock file never blocks anyone.

``write_file`` writes a file whole or not at all (``gpc._files.atomic_write``: a temporary file beside it,
flushed, renamed over it; the umask's permissions, or an existing file's own), and ``writing`` wraps a writer
that writes in place; either turns a failure part-way (a full disk, the file-size limit, an I/O error) into one
``WriteFailed`` line naming the file (exit code 2), and what was saved before stays.

During a session ``Checkpoints`` saves the policy at the end of every episode, and at most every ``seconds``
within an episode; every save is atomic.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import math
import os
import resource
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO, TextIO

from gpc._files import atomic_write, new_file_mode
from gpc.app.common import EXIT_WRITE_FAILED, CLIError, WriteFailed
from gpc.loop import EpisodeRecord, History, Observer, StepEvent

__all__ = [
    "EXIT_WRITE_FAILED",
    "Checkpoints",
    "OutputLock",
    "Outputs",
    "WriteFailed",
    "check_folder",
    "check_output",
    "ignore_file_size_signal",
    "make_folder",
    "policy_bytes_bound",
    "reason",
    "same_file",
    "write_failed",
    "write_file",
    "writing",
]


def ignore_file_size_signal() -> None:
    """Turn SIGXFSZ (a write past ``ulimit -f``) from a silent kill into an ``OSError`` (EFBIG) we can report."""
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def same_file(a: Path | None, b: Path | None) -> bool:
    """Whether two paths name the same existing file."""
    try:
        return a is not None and b is not None and a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def reason(exc: OSError) -> str:
    """An ``OSError`` in words, without its path (the message names the file itself)."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "the disk is full"
    if exc.errno == errno.EFBIG:
        return "the file-size limit (ulimit -f) is reached"
    if exc.errno == errno.EROFS:
        return "the file system is read-only"
    if exc.errno == errno.EIO:
        return "an input/output error (the disk or its connection failed)"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "permission denied (or the folder is immutable)"
    return exc.strerror or str(exc)


_reason = reason


def write_failed(path: Path | str, exc: OSError, what: str = "") -> WriteFailed:
    """The one-line error of a write that failed part-way: the file, why, and that what was saved before stays."""
    named = f"{what} {path}" if what else str(path)
    todo = {errno.ENOSPC: "free some space or choose another disk", errno.EDQUOT: "free some space or choose "
            "another disk", errno.EFBIG: "raise the limit or choose another path"}.get(exc.errno, "fix that")
    return WriteFailed(f"could not write {named}: {reason(exc)}; what was saved before is kept ({todo}, then run "
                       "the command again)")


def write_file(path: Path, content: bytes | str | Callable[[BinaryIO], None], what: str = "") -> Path:
    """Write ``path`` whole or not at all (``gpc._files.atomic_write``); a failure is ``write_failed``'s line.

    Args:
        path: the file.
        content: bytes, text (UTF-8), or a function that writes to a binary file.
        what: its name in messages ("the summary").
    """
    try:
        return atomic_write(path, content)
    except OSError as exc:
        raise write_failed(path, exc, what) from exc


@contextlib.contextmanager
def writing(path: Path, what: str = "") -> Iterator[None]:
    """Within the block, an ``OSError`` (a writer that writes ``path`` in place) is ``write_failed``'s line."""
    try:
        yield
    except OSError as exc:
        raise write_failed(path, exc, what) from exc


def make_folder(folder: Path, named: str) -> None:
    """Create ``folder`` (and its parents) for ``named`` output, or a one-line ``CLIError`` saying why not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:  # a file where a folder of the path should be
        blocking = next((p for p in [folder, *folder.parents] if p.exists() and not p.is_dir()), folder)
        raise CLIError(f"cannot write {named}: {blocking} is a file, not a folder; choose another path") from exc
    except OSError as exc:
        raise CLIError(f"cannot write {named}: cannot create the folder {folder}: {_reason(exc)}") from exc
    if not folder.is_dir():
        raise CLIError(f"cannot write {named}: {folder} is not a folder; choose another path")


def _probe(folder: Path, named: str, prefix: str) -> None:
    """Write and remove a small file in ``folder``: the one test of writability that holds for root too."""
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=prefix, suffix=".probe")
    except OSError as exc:
        raise CLIError(f"cannot write {named}: {_reason(exc)}") from exc
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(b"\0" * 4096)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        raise CLIError(f"cannot write {named}: {_reason(exc)}") from exc
    finally:
        Path(probe).unlink(missing_ok=True)


def _room(folder: Path, named: str, need_bytes: int, file_bytes: int) -> None:
    """Room for ``need_bytes`` in ``folder``'s file system, and ``file_bytes`` under the file-size limit."""
    if need_bytes:
        free = shutil.disk_usage(folder).free
        if free < need_bytes:
            raise CLIError(f"not enough room for {named}: {free / 1e6:.1f} MB free, it may need up to "
                           f"{need_bytes / 1e6:.1f} MB; free some space or choose another disk")
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if file_bytes and limit != resource.RLIM_INFINITY and limit < file_bytes:
        raise CLIError(f"{named} may need files of up to {file_bytes / 1e6:.1f} MB, over this process's file-size "
                       f"limit of {limit / 1e6:.1f} MB (ulimit -f)")


def check_folder(folder: Path, what: str, *, flag: str = "--out", need_bytes: int = 0, file_bytes: int = 0) -> None:
    """Check that the folder ``folder`` can take a command's outputs now, or a one-line ``CLIError``.

    It is created if it is not there; a file in its place (or in a parent's) is refused.

    Args:
        folder: the folder.
        what: its name in messages ("the reproduction's folder").
        flag: the option that named it.
        need_bytes: room the command will write into it at most.
        file_bytes: the largest file it will write there (the file-size limit).
    """
    named = f"{what} {folder}" + (f" ({flag})" if flag else "")
    if folder.exists() and not folder.is_dir():
        raise CLIError(f"{named} is a file, not a folder: give a folder (or a new name)")
    make_folder(folder, named)
    _probe(folder, named, ".gpc.")
    _room(folder, named, need_bytes, file_bytes or min(need_bytes, 1 << 20))


def check_output(path: Path, what: str, *, overwrite: bool, need_bytes: int = 0, flag: str = "",
                 replaces_own: bool = False) -> None:
    """Check that ``path`` can be written now, or raise a one-line ``CLIError`` that says why and what to do.

    Args:
        path: the file to be written.
        what: its name in messages ("the policy", "the recording").
        overwrite: an existing file may be replaced.
        need_bytes: room the file will need at most.
        flag: the option that named it (for messages).
        replaces_own: the existing file is the session's own input (``--policy-in`` = ``--policy-out``).
    """
    named = f"{what} {path}" + (f" ({flag})" if flag else "")
    if path.is_dir():
        raise CLIError(f"{named} is a folder: give a file path")
    if path.exists() and not (overwrite or replaces_own):
        raise CLIError(f"{named} exists: pass --overwrite to replace it, or choose another path")
    folder = path.parent
    make_folder(folder, named)
    _probe(folder, named, f".{path.name}.")
    if need_bytes:
        free = shutil.disk_usage(folder).free
        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if free < need_bytes:
            raise CLIError(f"not enough room for {named}: {free / 1e6:.1f} MB free, it may need up to "
                           f"{need_bytes / 1e6:.1f} MB; free some space or choose another disk")
        if limit != resource.RLIM_INFINITY and limit < need_bytes:
            raise CLIError(f"{named} may need up to {need_bytes / 1e6:.1f} MB, over this process's file-size "
                           f"limit of {limit / 1e6:.1f} MB (ulimit -f)")


def policy_bytes_bound(learner: Any, steps: int) -> int:
    """An upper bound on the size of the learner's policy file after at most ``steps`` more corrections.

    GPC stores per action dimension the inputs, targets and the packed Cholesky factor of both GPs, so the
    file grows as n²/2 with n points, n at most the budget (``max_policy_points``, ``max_human_points``).
    COACH's file is its two weight grids and never grows.
    """
    config = learner.config
    k, d = learner.action_dim, learner.observation_dim
    if hasattr(config, "max_policy_points"):
        now = sum(len(gp) for gp in learner.policies) // max(k, 1)
        n_p = min(config.max_policy_points, now + steps)
        n_h = min(config.max_human_points, now + steps)
        per_dim = n_p * (n_p + 1) / 2 + n_p * (d + 2) + n_h * (n_h + 1) / 2 + n_h * (d + 3)
        return int(8 * k * per_dim) + 1_000_000
    return int(8 * 2 * k * getattr(config, "feature_count", 1)) + 1_000_000


def _resolved(path: Path) -> Path:
    """``path`` with its symbolic links followed (also when the file itself does not exist yet)."""
    return Path(os.path.realpath(path))


def _holder(fd: int) -> str:
    with contextlib.suppress(OSError):
        return os.pread(fd, 32, 0).decode(errors="replace").strip()
    return ""


def _busy(path: Path, holder: str) -> CLIError:
    return CLIError(f"another gpc session{f' (process {holder})' if holder else ''} is writing {path}: wait for it "
                    "to end, or choose another path")


class OutputLock:
    """Exclusive locks on the outputs of one command, so that no second live gpc process writes them.

    A file's lock is a hidden ``.NAME.lock`` beside its resolved path (a symbolic link to a file leads to the
    target's lock), and, where the file exists, a lock on the file itself (a hard link is the same inode). A
    folder's lock is ``.gpc.lock`` inside it. ``hold`` also locks a file that another writer writes in place
    (a recording: Rerun truncates and writes the same inode), creating it empty if needed.

    Args:
        paths: the files to lock (None entries are skipped).
        folders: the folders to lock.

    Raises:
        CLIError: from ``acquire`` when another process holds one of the locks.
    """

    def __init__(self, paths: list[Path | None], folders: list[Path] = ()) -> None:
        self.paths = [p for p in paths if p is not None]
        self.folders = list(folders)
        self._held: list[tuple[Path | None, int]] = []
        self._inodes: set[tuple[int, int]] = set()

    @staticmethod
    def lock_path(path: Path) -> Path:
        """The hidden lock file of the file ``path`` (beside the file its links lead to)."""
        target = _resolved(path)
        return target.with_name(f".{target.name}.lock")

    def _lock_file(self, lock: Path, path: Path) -> None:
        """Take the lock file ``lock`` (of ``path``), making sure it is still the file of that name once held."""
        while True:
            try:
                fd = os.open(lock, os.O_RDWR | os.O_CREAT, new_file_mode(lock))
            except OSError as exc:
                raise CLIError(f"cannot write {path}: {_reason(exc)}") from exc
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder(fd)
                os.close(fd)
                raise _busy(path, holder) from None
            try:
                now = os.stat(lock)
            except FileNotFoundError:
                now = None
            held = os.fstat(fd)
            if now is None or (now.st_dev, now.st_ino) != (held.st_dev, held.st_ino):
                os.close(fd)  # its holder removed it as we opened it: lock the new one
                continue
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
            self._held.append((lock, fd))
            return

    def _lock_inode(self, path: Path, create: bool) -> None:
        """Lock the file itself (its inode, whatever its name): the same file under a hard link is found."""
        try:
            fd = os.open(path, (os.O_RDWR | os.O_CREAT) if create else os.O_RDONLY, new_file_mode(path))
        except FileNotFoundError:
            return
        except OSError as exc:
            if create:
                raise CLIError(f"cannot write {path}: {_reason(exc)}") from exc
            return  # unreadable: the checks that follow say why it cannot be written
        held = os.fstat(fd)
        if (held.st_dev, held.st_ino) in self._inodes:  # locked already (taken at acquire, held on now)
            os.close(fd)
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise _busy(path, "") from None
        self._inodes.add((held.st_dev, held.st_ino))
        self._held.append((None, fd))

    def acquire(self) -> OutputLock:
        """Take every lock, or none (and a ``CLIError`` naming the session that holds it)."""
        try:
            for path in self.paths:
                lock = self.lock_path(path)
                make_folder(lock.parent, str(path))
                self._lock_file(lock, path)
                if not path.is_dir():
                    self._lock_inode(path, create=False)
            for folder in self.folders:
                target = _resolved(folder)
                make_folder(target, str(folder))
                self._lock_file(target / ".gpc.lock", folder)
        except BaseException:
            self.release()
            raise
        return self

    def hold(self, path: Path) -> None:
        """Lock ``path`` itself for a writer that writes it in place, creating it empty if it is not there."""
        self._lock_inode(path, create=True)

    def release(self) -> None:
        """Drop the locks and their files."""
        for lock, fd in reversed(self._held):
            if lock is not None:
                with contextlib.suppress(OSError):
                    lock.unlink(missing_ok=True)
            os.close(fd)
        self._held = []
        self._inodes = set()

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


class Outputs:
    """The outputs of one command: each checked before work starts and locked until the command ends.

    The one output layer every writing command uses (``gpc export`` and later commands too)::

        with contextlib.ExitStack() as stack:
            outputs = stack.enter_context(Outputs())
            path = outputs.file(options.out, "the data set", flag="--out", overwrite=options.overwrite,
                                need_bytes=bound)
            ...  # the work
            write_file(path, data, "the data set")   # or: with writing(path, "the data set"): ...

    Every failure is a one-line ``CLIError`` (exit code 2) before the work starts; ``write_file`` and
    ``writing`` make a failure part-way one line naming the file. Files that ``file(..., in_place=True)``
    created empty and that are still empty when the command ends are removed.
    """

    def __init__(self) -> None:
        self._locks: list[OutputLock] = []
        self._created: list[Path] = []

    def file(self, path: Path, what: str, *, flag: str = "", overwrite: bool = False, need_bytes: int = 0,
             replaces_own: bool = False, in_place: bool = False) -> Path:
        """Lock and check one file the command will write; returns ``path``.

        Args:
            path: the file.
            what: its name in messages ("the recording").
            flag: the option that named it.
            overwrite: an existing file may be replaced (``--overwrite``).
            need_bytes: room it will need at most.
            replaces_own: the existing file is the command's own (its input, or a name it claimed).
            in_place: another writer writes it in place (Rerun's file sink): the file itself stays locked, and
                is created empty now.
        """
        lock = OutputLock([path]).acquire()
        self._locks.append(lock)
        check_output(path, what, overwrite=overwrite, need_bytes=need_bytes, flag=flag, replaces_own=replaces_own)
        if in_place:
            existed = path.exists()
            lock.hold(path)
            if not existed:
                self._created.append(path)
        return path

    def folder(self, path: Path, what: str, *, flag: str = "--out", need_bytes: int = 0,
               file_bytes: int = 0) -> Path:
        """Check and lock a folder the command writes into (created if needed); returns ``path``.

        Args:
            path: the folder.
            what: its name in messages ("the search's folder").
            flag: the option that named it.
            need_bytes: room the command will write into it at most.
            file_bytes: the largest single file it writes there.
        """
        named = f"{what} {path}" + (f" ({flag})" if flag else "")
        if path.exists() and not path.is_dir():
            raise CLIError(f"{named} is a file, not a folder: give a folder (or a new name)")
        check_folder(path, what, flag=flag, need_bytes=need_bytes, file_bytes=file_bytes)
        lock = OutputLock([], [path])
        try:
            lock.acquire()
        except CLIError as exc:
            raise CLIError(f"{exc}".replace(" is writing ", f" is writing {what} ", 1)) from None
        self._locks.append(lock)
        return path

    def close(self) -> None:
        """Release every lock; remove the files created empty that nothing was written to."""
        for path in self._created:
            with contextlib.suppress(OSError):
                if path.stat().st_size == 0:
                    path.unlink()
        self._created = []
        for lock in reversed(self._locks):
            lock.release()
        self._locks = []

    def __enter__(self) -> Outputs:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Checkpoints(Observer):
    """Saves the policy atomically after every episode with corrections, and within an episode every ``seconds``.

    A SIGKILL, a crash or a power cut then costs at most the current episode (or ``seconds`` of it): the file
    at ``path`` is always a whole policy, the last one saved. A save that fails (a full disk) is one warning
    and the session goes on; the recording still holds every correction (``gpc replay``).

    Args:
        learner: the session's learner.
        path: the policy file.
        seconds: the most time between two saves within an episode (inf: only at episode ends).
        stream: where warnings go.

    Attributes:
        history: the session's ``History`` once it has ended (also when a second Ctrl-C cut it short).
        saved: how many times the policy was saved.
        error: the last save's ``OSError``, or None.
    """

    def __init__(self, learner: Any, path: Path | None, seconds: float = 60.0, stream: TextIO | None = None) -> None:
        self.learner = learner
        self.path = path
        self.seconds = float(seconds)
        self.stream = stream or sys.stderr
        self.history: History | None = None
        self.saved = 0
        self.error: OSError | None = None
        self._dirty = False
        self._last = time.monotonic()

    def on_step(self, event: StepEvent) -> None:
        """Note a correction; save if the last save is older than ``seconds``."""
        if event.update is not None:
            self._dirty = True
            if math.isfinite(self.seconds) and time.monotonic() - self._last >= self.seconds:
                self.save()

    def on_episode_end(self, record: EpisodeRecord) -> None:
        """Save what the episode taught."""
        if self._dirty:
            self.save()

    def on_session_end(self, history: History) -> None:
        """Keep the history (the final save is the caller's, with signals held off)."""
        self.history = history

    def save(self, final: bool = False) -> Path | None:
        """Save now; on failure warn (or, for the final save, return None with ``error`` set)."""
        if self.path is None:
            return None
        try:
            path = self.learner.save(self.path)
        except OSError as exc:
            if self.error is None and not final:
                print(f"gpc: warning: could not save the checkpoint {self.path}: {_reason(exc)}; the session goes "
                      "on, and the recording keeps every correction (`gpc replay`)", file=self.stream)
            self.error = exc
            return None
        self.error = None
        self.saved += 1
        self._dirty = False
        self._last = time.monotonic()
        return path

    def failure(self) -> str:
        """The last failure in words."""
        return _reason(self.error) if self.error is not None else ""
