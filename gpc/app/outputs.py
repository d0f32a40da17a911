"""What a session writes, made safe: checked before the first step, locked, never overwritten silently.

Every output (a policy, a recording) is checked before the session starts, so that a fault is one line and
exit code 2 before anyone has taught anything:

- writable by trying (a probe file in its folder: permission bits say nothing when the user is root, and a
  read-only mount or an immutable folder says so only when written to);
- not a folder, and not an existing file unless ``--overwrite`` (or, for a policy, the file ``--policy-in``
  read: continuing a policy in place is what its owner asked for);
- room for it: the free space of its file system and the process's file-size limit;
- no other live session writing it: an exclusive ``flock`` on a hidden ``.NAME.lock`` beside it, held until
  the session ends (the kernel releases it when a process dies, even by SIGKILL, so a stale lock file never
  blocks anyone).

During the session ``Checkpoints`` saves the policy at the end of every episode, and at most every
``seconds`` within an episode; every save is atomic (``gpc.learner.write_policy_file``).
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
from pathlib import Path
from typing import Any, TextIO

from gpc.app.common import EXIT_WRITE_FAILED, CLIError
from gpc.loop import EpisodeRecord, History, Observer, StepEvent

__all__ = [
    "EXIT_WRITE_FAILED",
    "Checkpoints",
    "OutputLock",
    "check_output",
    "ignore_file_size_signal",
    "policy_bytes_bound",
    "same_file",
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


def _reason(exc: OSError) -> str:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "the disk is full"
    if exc.errno == errno.EFBIG:
        return "the file-size limit (ulimit -f) is reached"
    if exc.errno == errno.EROFS:
        return "the file system is read-only"
    return exc.strerror or str(exc)


def make_folder(folder: Path, named: str) -> None:
    """Create ``folder`` (and its parents) for ``named`` output, or a one-line ``CLIError`` saying why not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:  # a file where a folder of the path should be
        blocking = next((p for p in [folder, *folder.parents] if p.exists() and not p.is_dir()), folder)
        raise CLIError(f"cannot write {named}: {blocking} is a file, not a folder; choose another path") from exc
    except OSError as exc:
        raise CLIError(f"cannot create the folder of {named}: {_reason(exc)}") from exc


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
    if not folder.is_dir():
        raise CLIError(f"cannot write {named}: {folder} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".probe")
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


class OutputLock:
    """Exclusive locks on the outputs of one session, so that no second live session writes them.

    Args:
        paths: the files to lock (None entries are skipped).

    Raises:
        CLIError: from ``acquire`` when another process holds one of the locks.
    """

    def __init__(self, paths: list[Path | None]) -> None:
        self.paths = [p for p in paths if p is not None]
        self._held: list[tuple[Path, int]] = []

    @staticmethod
    def lock_path(path: Path) -> Path:
        """The hidden lock file beside ``path``."""
        return path.with_name(f".{path.name}.lock")

    def acquire(self) -> OutputLock:
        """Take every lock, or none (and a ``CLIError`` naming the session that holds it)."""
        for path in self.paths:
            lock = self.lock_path(path)
            try:
                make_folder(lock.parent, str(path))
            except CLIError:
                self.release()
                raise
            try:
                fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                self.release()
                raise CLIError(f"cannot write {path}: {_reason(exc)}") from exc
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
                os.close(fd)
                self.release()
                raise CLIError(f"another gpc session{f' (process {holder})' if holder else ''} is writing {path}: "
                               "wait for it to end, or choose another path") from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
            self._held.append((lock, fd))
        return self

    def release(self) -> None:
        """Drop the locks and their files."""
        for lock, fd in self._held:
            with contextlib.suppress(OSError):
                lock.unlink(missing_ok=True)
            os.close(fd)
        self._held = []

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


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
