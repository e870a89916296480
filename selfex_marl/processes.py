"""How the processes of a command end: SIGTERM handled like Ctrl-C, children dying with their parent.

``timeout``, Docker and systemd stop a process with SIGTERM, whose default action kills it
on the spot: an ``.rrd`` recording would lose its footer and a process pool its cleanup.
While :func:`sigterm_as_interrupt` is active, SIGTERM raises :class:`Terminated`, a
``KeyboardInterrupt``, so that every path that already handles Ctrl-C (recordings closed,
workers and agent processes stopped, finished results kept) handles it too; the command
then exits with 143 (128 + SIGTERM), the status a shell reports for a process SIGTERM ended.

A process this package starts (a ``reproduce`` worker, a tcp agent) calls
:func:`die_with_parent` first, so that even a SIGKILL of the command, which no handler
sees, leaves no process behind.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from collections.abc import Iterator

INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT)."""
TERMINATED = 143
"""Exit status after SIGTERM (128 + SIGTERM)."""


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when the process receives SIGTERM."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


def exit_status(interrupt: KeyboardInterrupt) -> int:
    """143 for SIGTERM (:class:`Terminated`), 130 for Ctrl-C."""
    return TERMINATED if isinstance(interrupt, Terminated) else INTERRUPTED


def describe(interrupt: KeyboardInterrupt) -> str:
    """``"terminated (SIGTERM)"`` or ``"interrupted (Ctrl-C)"``."""
    return "terminated (SIGTERM)" if isinstance(interrupt, Terminated) else "interrupted (Ctrl-C)"


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated`; the previous handler comes back after.

    Does nothing outside the main thread (Python runs signal handlers only there).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt()


@contextlib.contextmanager
def ctrl_c_at_once() -> Iterator[None]:
    """Within the block, Ctrl-C raises ``KeyboardInterrupt`` where the program is, as outside asyncio.

    ``asyncio.run`` defers the first Ctrl-C to the task's next ``await``: during a long
    physics phase, one synchronous ``env.step``, that is only when the phase ends. With
    this handler in place ``asyncio.run`` installs none, and the env's chunked physics
    stops within a chunk. Only in the main thread, and only over Python's default handler.
    """
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    signal.signal(signal.SIGINT, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


_PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int) -> None:
    """Asks Linux to SIGKILL this process when its parent dies (no orphans even on SIGKILL).

    Exits at once if ``parent`` (the pid it was started by) is already gone. Elsewhere
    than Linux only that check is made.
    """
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass
    if parent and os.getppid() != parent:  # it died before we asked
        os._exit(1)
