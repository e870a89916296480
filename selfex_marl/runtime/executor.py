"""Where runs execute: local worker processes (the default) or Ray, one interface for both.

``reproduce``, ``calibrate``, ``search`` and ``upper-bound`` hand every run to an
:class:`Executor` and wait on the :class:`concurrent.futures.Future` it returns, so the
code that plans runs, saves them and reports progress is the same whichever executor
runs them, and so are the results: a run is a pure function of its arguments.

* :class:`LocalExecutor` - a pool of ``spawn``-ed processes on this machine (``--workers``).
* :class:`RayExecutor` - Ray tasks (``--ray`` starts a local instance with ``--workers``
  CPUs; ``--ray ADDRESS`` joins a running cluster, e.g. ``ray://head:10001`` or ``auto``).
  Ray is the optional extra ``selfex-marl[ray]``. A task's function and arguments are
  pickled to the worker and its result comes back to this process, which writes every
  file: nothing is written on the cluster's nodes but the pre-experiment cache.

Ctrl-C (and SIGTERM, which the CLI turns into one) is the parent's: local workers ignore
SIGINT and die with the parent even when it is SIGKILLed, and :meth:`Executor.stop`
cancels what has not started and stops what runs (their unfinished runs are lost, none else).
"""

from __future__ import annotations

import os
import signal
import socket
from abc import ABC, abstractmethod
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

from selfex_marl.processes import die_with_parent



_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}
CONNECT_TIMEOUT = 10.0
MANAGER_JOIN_TIMEOUT = 30.0
"""Seconds :meth:`LocalExecutor.stop` waits for the pool's manager thread once its workers are dead."""
"""Seconds ``--ray ADDRESS`` may take to accept a connection before the command gives up."""


class ExecutorUnavailable(OSError):
    """The executor asked for cannot be had: Ray is not installed, or its cluster cannot be reached.

    An ``OSError``, so the command line reports it in one line, exit 2.
    """


def init_worker(parent: int) -> None:
    """Worker initialiser: Ctrl-C is the parent's to handle (it stops the workers), and the
    worker dies with the parent (``parent``, its pid), even when that is SIGKILLed.

    A worker starts with SIGINT and SIGTERM blocked (see :meth:`LocalExecutor.submit`);
    they are unblocked here, so a ``terminate()`` sent meanwhile takes effect now.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)


def make_executor(workers: int | None = None, ray: str | None = None,
                  connect_timeout: float = CONNECT_TIMEOUT) -> Executor:
    """Local processes (``ray=None``), a local Ray instance (``ray=""``) or the Ray cluster at ``ray``.

    Args:
        workers: runs at once; default all cores (on a cluster: its CPUs).
        connect_timeout: seconds the cluster at ``ray`` may take to accept a connection.

    Raises:
        ExecutorUnavailable: Ray is not installed, or the cluster cannot be reached.
        ValueError: ``ray`` is not an address Ray takes.
    """
    if ray is None:
        return LocalExecutor(workers or os.cpu_count() or 1)
    if ray == "":
        return RayExecutor(workers or os.cpu_count() or 1)
    return RayExecutor(workers, address=ray, connect_timeout=connect_timeout)


def check_reachable(address: str, timeout: float) -> None:
    """Checks that something accepts a connection at a Ray ``address`` (``auto`` is Ray's to find).

    ``ray.init`` retries an address nobody answers at for minutes, deaf to Ctrl-C; a plain
    connection with a deadline finds that out first.

    Raises:
        ValueError: ``address`` is not ``auto``, ``host:port`` or ``ray://host:port``.
        ExecutorUnavailable: the connection is refused or not accepted within ``timeout``.
    """
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--ray {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = "no answer within {:g} s".format(timeout) if isinstance(exc, TimeoutError) else exc.strerror or exc
        raise ExecutorUnavailable(f"--ray {address!r}: cannot connect ({reason}); is a Ray cluster running there? "
                                  "(ray status on its head node)") from None


class Executor(ABC):
    """Runs functions of picklable arguments somewhere, returning futures. A context manager."""

    workers: int
    """How many runs go at once (a search keeps this many in flight)."""

    @abstractmethod
    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Schedules ``fn(*args)``; ``fn`` must be importable by name (a module-level function)."""

    @abstractmethod
    def stop(self) -> None:
        """Cancels what has not started and stops what runs; the executor is closed after."""

    @abstractmethod
    def close(self) -> None:
        """Waits for submitted work, then frees the workers."""

    def describe(self) -> str:
        """A short description for the terminal, e.g. ``2 local processes``."""
        return f"{self.workers} {type(self).__name__}"

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.stop()


class LocalExecutor(Executor):
    """A pool of ``workers`` spawned processes that ignore SIGINT.

    The pool starts on the first :meth:`submit`, so an executor that is never used costs nothing.
    """

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                             initializer=init_worker, initargs=(os.getpid(),))
        # submit may spawn a worker and write its start-up data down a pipe: a Ctrl-C or
        # SIGTERM in the middle would cut that write and the half-started worker would die
        # with an EOFError traceback. Both wait until the submit is done.
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            return self._pool.submit(fn, *args)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)

    def stop(self) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        # No public way to stop running workers before Python 3.14 (terminate_workers).
        processes = list((getattr(pool, "_processes", None) or {}).values())
        manager = getattr(pool, "_executor_manager_thread", None)  # shutdown() forgets it
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(timeout=10)
            if process.is_alive():  # still starting, SIGTERM blocked (submit): no waiting on it
                process.kill()
                process.join(timeout=10)
        # The pool's manager thread notices the dead workers and closes its wake-up pipe.
        # Python's exit hook for pools (concurrent.futures.process._python_exit) writes to
        # that pipe without the pool's lock: were the thread still closing it, the write
        # could hit the closed descriptor ("OSError: [Errno 9] Bad file descriptor" at exit).
        # Once the thread is joined the pipe is closed and the hook's write is skipped.
        if manager is not None:
            manager.join(timeout=MANAGER_JOIN_TIMEOUT)

    def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True)

    def describe(self) -> str:
        return f"{self.workers} local process{'es' if self.workers > 1 else ''}"


class RayExecutor(Executor):
    """Ray tasks of one CPU each, on a local instance (``address=None``) or a cluster.

    Args:
        workers: CPUs of the local instance; on a cluster, runs in flight (default: the
            cluster's CPUs).
        address: a Ray address (``ray://host:10001``, ``host:6379``, ``auto``) or None.
        connect_timeout: seconds ``address`` may take to accept a connection (:func:`check_reachable`).

    Raises:
        ExecutorUnavailable: Ray is not installed (``pip install 'selfex-marl[ray]'``), or
            the cluster cannot be reached or refuses to start.
        ValueError: ``address`` is not an address Ray takes.
    """

    def __init__(self, workers: int | None, address: str | None = None,
                 connect_timeout: float = CONNECT_TIMEOUT) -> None:
        if address is not None:
            check_reachable(address, connect_timeout)
        try:
            import ray
        except ImportError:
            raise ExecutorUnavailable("--ray needs Ray, which is not installed: pip install 'selfex-marl[ray]'") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            try:
                if address is None:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                             configure_logging=False)
                else:
                    ray.init(address=address, log_to_driver=False, configure_logging=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = "a local Ray instance" if address is None else f"the Ray cluster at {address!r}"
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise ExecutorUnavailable(f"--ray: {where} could not be started or joined: {first}") from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = workers if workers is not None else cpus
        self._address = address
        self._remotes: dict[Callable[..., Any], Any] = {}
        self._refs: list[Any] = []

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        remote = self._remotes.get(fn)
        if remote is None:
            remote = self._remotes[fn] = self._ray.remote(num_cpus=1, max_retries=0)(fn)
        ref = remote.remote(*args)
        self._refs.append(ref)
        return ref.future()

    def stop(self) -> None:
        for ref in self._refs:
            try:
                self._ray.cancel(ref, force=True)
            except Exception:  # already finished or gone: nothing to cancel
                pass
        self._refs = []
        self._shutdown()

    def close(self) -> None:
        self._refs = []
        self._shutdown()

    def _shutdown(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()

    def describe(self) -> str:
        where = "a local Ray instance" if self._address is None else f"the Ray cluster at {self._address}"
        return f"{self.workers} Ray worker(s) on {where}"
