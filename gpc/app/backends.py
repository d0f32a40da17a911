"""Where the runs of a sweep execute: a local process pool (the default) or Ray (a local Ray, or a cluster).

A backend maps a function over items and yields each (item, result, error) as it finishes, in any order;
the driver (``gpc.app.experiments.sweep.run_sweep``) stores every result itself, so the files a sweep leaves do not
depend on the backend. The runs are seeded, so a run's result is the same whichever backend ran it.

- ``LocalBackend``: a spawned ``ProcessPoolExecutor``. Its workers watch their parent and exit when it is
  gone, so a SIGKILL of the driver leaves no worker blocked on a pipe.
- ``RayBackend``: Ray tasks of one CPU each. Without an address it starts a local Ray (``jobs`` CPUs, no
  dashboard) and stops it afterwards; with ``--address auto`` or ``ray://HOST:PORT`` it joins a running
  cluster, whose nodes must have this package installed. Ray is an optional extra (``pip install
  'gpc[ray]'``); ``require_ray`` says so in one line when it is missing.
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from gpc._threads import BLAS_VARIABLES, one_blas_thread
from gpc.app.common import CLIError

__all__ = ["BACKENDS", "INSTALL_RAY", "Backend", "LocalBackend", "RayBackend", "make_backend", "require_ray"]

BACKENDS = ("local", "ray")
INSTALL_RAY = "--backend ray needs Ray: pip install 'gpc[ray]' (from a checkout: pip install -e '.[ray]')"

Outcome = tuple[Any, Any, BaseException | None]
"""What a backend yields per item: the item, its result (None on failure) and the error (None on success)."""


def require_ray() -> Any:
    """The ``ray`` module, or a ``CLIError`` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise CLIError(INSTALL_RAY) from None
    return ray


def _start_worker(parent: int) -> None:
    """A pool worker: deaf to Ctrl-C and SIGTERM, which reach the whole process group; gone with its parent.

    The parent decides what a signal means (the running sessions finish and are kept, the queued ones are
    cancelled; another Ctrl-C stops them): a worker that died of it would turn finished work into failures.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _watch_parent(parent)


def _watch_parent(parent: int, interval: float = 0.5) -> None:
    """In a worker: exit as soon as the process that started the pool is gone (reparented)."""

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(interval)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()


class Backend:
    """Runs a function over items in parallel; subclasses say where."""

    name = ""

    drains = False
    """Whether ``map_unordered`` with ``stop`` still yields what was running (else the caller stops reading)."""

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any],
                      stop: Callable[[], bool] | None = None) -> Iterator[Outcome]:
        """Yield (item, result, error) per item as each finishes; closing the iterator cancels what is left."""
        raise NotImplementedError  # pragma: no cover - every backend overrides it

    def describe(self) -> str:
        """A few words for progress lines, e.g. "2 processes"."""
        raise NotImplementedError  # pragma: no cover - every backend overrides it


class LocalBackend(Backend):
    """A spawned process pool of ``jobs`` workers with one BLAS thread each (the default backend)."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        self.jobs = max(1, int(jobs))

    def describe(self) -> str:
        """E.g. "2 processes"."""
        return f"{self.jobs} process{'es' if self.jobs != 1 else ''}"

    drains = True
    """With ``stop``, the runs already running still come out (the caller keeps iterating)."""

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any],
                      stop: Callable[[], bool] | None = None) -> Iterator[Outcome]:
        """The items as pool tasks; leaving early cancels the queued ones and waits for the running ones.

        Once ``stop()`` is true the queued ones are cancelled, and those running still come out as they finish.
        """
        import multiprocessing

        # Spawned workers inherit one BLAS thread each: on 2 cores, oversubscription costs many times over.
        one_blas_thread(force=True)
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=context, initializer=_start_worker,
                                   initargs=(os.getpid(),))
        futures = {pool.submit(fn, item): item for item in items}
        try:
            for future in as_completed(futures):
                if future.cancelled():
                    continue
                error = future.exception()
                yield futures[future], None if error else future.result(), error
                if stop is not None and stop():
                    for queued in futures:
                        queued.cancel()  # only those not started: the running ones finish and are yielded
        finally:
            for future in futures:
                future.cancel()
            try:
                pool.shutdown(wait=True)  # the running sessions finish (and are kept)
            except KeyboardInterrupt:  # another Ctrl-C while waiting for them: stop them now
                for process in list((getattr(pool, "_processes", None) or {}).values()):
                    process.kill()
                pool.shutdown(wait=False, cancel_futures=True)
                raise


class RayBackend(Backend):
    """Ray tasks of one CPU each, on a local Ray (``address`` None) or on the cluster at ``address``.

    Args:
        jobs: the CPUs of the local Ray (ignored on a cluster, which offers what its nodes have).
        address: None for a local Ray started here; ``auto`` or ``ray://HOST:PORT`` for a running cluster.
    """

    name = "ray"

    def __init__(self, jobs: int, address: str | None = None) -> None:
        self.ray = require_ray()
        self.jobs = max(1, int(jobs))
        self.address = address
        check_address(address)

    def describe(self) -> str:
        """E.g. "a local Ray of 2 CPUs" or "the Ray cluster at auto"."""
        return f"the Ray cluster at {self.address}" if self.address else f"a local Ray of {self.jobs} CPUs"

    def start(self) -> bool:
        """Connect to (or start) Ray unless already connected; True if this call did (and should shut it down)."""
        ray = self.ray
        if ray.is_initialized():
            return False
        env = {"env_vars": {var: "1" for var in BLAS_VARIABLES}}
        try:
            if self.address:
                ray.init(address=self.address, runtime_env=env, log_to_driver=False, logging_level="error")
            else:
                ray.init(num_cpus=self.jobs, include_dashboard=False, runtime_env=env, log_to_driver=False,
                         logging_level="error", object_store_memory=256 * 1024 * 1024)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = f"at {self.address}" if self.address else "locally"
            raise CLIError(f"could not start or reach Ray {where}: {str(exc).splitlines()[0]}") from exc
        return True

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any],
                      stop: Callable[[], bool] | None = None) -> Iterator[Outcome]:
        """The items as Ray tasks; leaving early cancels every task not yet finished (``stop`` is the caller's)."""
        ray = self.ray
        started = self.start()
        try:
            task = ray.remote(num_cpus=1, max_retries=0)(fn)
            refs = {task.remote(item): item for item in items}
            pending = list(refs)
            try:
                while pending:
                    # In short waits: a Ctrl-C that one of Ray's threads received is handled between them.
                    ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                    for ref in ready:
                        try:
                            yield refs[ref], ray.get(ref), None
                        except ray.exceptions.RayTaskError as exc:  # the function's own error, as a pool gives it
                            cause = exc.cause if isinstance(exc.cause, BaseException) else exc
                            yield refs[ref], None, cause
                        except ray.exceptions.RayError as exc:  # a lost worker or node
                            yield refs[ref], None, exc
            finally:
                for ref in pending:
                    ray.cancel(ref, force=True)
        finally:
            if started:
                ray.shutdown()


def check_address(address: str | None, timeout: float = 5.0) -> None:
    """A cluster address that answers, or a ``CLIError`` at once (Ray itself retries a dead address for minutes).

    ``auto`` (the cluster this machine runs or names in ``RAY_ADDRESS``) is left to Ray; ``HOST:PORT`` and
    ``ray://HOST:PORT`` must accept a connection within ``timeout`` seconds.
    """
    if not address or address == "auto":
        return
    where = address.split("://", 1)[-1].rstrip("/")
    host, sep, port = where.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise CLIError(f"--address expects auto, HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise CLIError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc}; is it running (`ray "
                       "start --head` on its head node)?") from None


def make_backend(name: str, jobs: int, address: str | None = None) -> Backend:
    """The backend called ``name`` ("local" or "ray"); ``address`` only with Ray."""
    if name == "local":
        if address:
            raise CLIError("--address needs --backend ray")
        return LocalBackend(jobs)
    if name == "ray":
        return RayBackend(jobs, address)
    raise CLIError(f"unknown backend {name!r}: use {' or '.join(BACKENDS)}")
