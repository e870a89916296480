"""One TCP connection read as frames, by an asyncio protocol: no reader task, no per-read timer.

Every link of the tcp transport (environment <-> agent, agent <-> neighbour) is a
:class:`FrameConnection`. Bytes are split into frames (4-byte big-endian length, then the
payload) as they arrive by the one decoder, :class:`~selfex_marl.messaging.framing.FrameDecoder`,
and each payload is handed to the connection's handler at once, inside the event
loop's read callback: a frame costs no task switch and no timer. Frames that arrive
before a handler is set (a peer may talk right after its handshake) are kept and handed
over when it is.

Bounds (every wait has one):

* ``idle_timeout``: a connection that carries no complete frame for that long is closed
  (one timer per connection, re-armed lazily, not one per frame);
* ``max_size``: a frame that declares more is refused and the connection closed (its body
  was not read, so the stream is no longer at a frame boundary);
* ``max_buffer``: a peer that does not read what it is sent is given up when the unsent
  bytes pass this.

When the connection ends, for whatever reason (the peer closed, a frame error, idle,
:meth:`FrameConnection.abort`), ``on_end(reason)`` is called exactly once.
"""

from __future__ import annotations

import asyncio
import collections
import sys
from collections.abc import Callable
from typing import Any

from selfex_marl.messaging.framing import DEFAULT_MAX_SIZE, FrameDecoder
from selfex_marl.messaging.messages import MessageError


class FutureQueue:
    """``put_nowait`` and ``get`` of a queue for one consumer, where ``get`` returns a future.

    Awaiting a future needs no task, unlike ``asyncio.Queue.get`` (the runner wraps every
    wait for a reply in ``asyncio.ensure_future``).
    """

    def __init__(self) -> None:
        self._items: collections.deque[Any] = collections.deque()
        self._waiter: asyncio.Future[Any] | None = None

    def put_nowait(self, item: Any) -> None:
        """Hands ``item`` to the waiting ``get``, or keeps it for the next."""
        waiter, self._waiter = self._waiter, None
        if waiter is not None and not waiter.done():  # a cancelled wait leaves the item queued
            waiter.set_result(item)
        else:
            self._items.append(item)

    def get(self) -> asyncio.Future[Any]:
        """A future of the next item."""
        future = asyncio.get_running_loop().create_future()
        if self._items:
            future.set_result(self._items.popleft())
        else:
            self._waiter = future
        return future


class FrameConnection(asyncio.Protocol):
    """A TCP connection as a sequence of frames (see the module docstring).

    Args:
        max_size: largest accepted payload, in bytes.
        idle_timeout: seconds without a complete frame before the connection is closed.
        max_buffer: unsent bytes beyond which a peer that does not read is given up
            (default ``16 * max_size``).
        deadline: ``(seconds, reason)``: abort with ``reason`` that long after the connection
            is made unless :meth:`cancel_deadline` is called first (a handshake's bound).
        greeting: bytes written as soon as the connection is made (a listener's ``Challenge``).
    """

    def __init__(self, *, max_size: int = DEFAULT_MAX_SIZE, idle_timeout: float = 300.0,
                 max_buffer: int | None = None, deadline: tuple[float, str] | None = None,
                 greeting: bytes = b"") -> None:
        self._greeting = greeting
        self.max_size, self.idle_timeout = max_size, idle_timeout
        self.max_buffer = 16 * max_size if max_buffer is None else max_buffer
        self._deadline_spec = deadline
        self._deadline: asyncio.TimerHandle | None = None
        self.transport: asyncio.Transport | None = None
        self.peer: object = None
        """The peer's address, for messages."""
        self._on_frame: Callable[[bytes], None] | None = None
        self._on_end: Callable[[str], None] | None = None
        self._kept: list[bytes] = []
        self._decoder = FrameDecoder(max_size)
        self._end: str | None = None  # why we close, when we do
        self.bad_frame: str | None = None
        """Set when the stream ended on a frame that could not be read: "oversized" or "truncated"."""
        self._ended = False
        self._last = 0.0
        self._timer: asyncio.TimerHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    # ----- handlers ---------------------------------------------------------------------

    def set_handlers(self, on_frame: Callable[[bytes], None], on_end: Callable[[str], None]) -> None:
        """Hands every frame to ``on_frame`` (the ones kept so far first); ``on_end(reason)`` once at the end."""
        self._on_frame, self._on_end = on_frame, on_end
        kept, self._kept = self._kept, []
        for i, payload in enumerate(kept):
            if self._on_frame is not on_frame or self._end is not None:  # replaced or closed meanwhile
                self._kept = kept[i:] + self._kept
                break
            on_frame(payload)
        if self._ended:
            self._finish()

    def hold(self) -> None:
        """Keeps the frames that arrive from now on until :meth:`set_handlers` (``on_end`` stays)."""
        self._on_frame = None

    def set_idle_timeout(self, seconds: float) -> None:
        """Bounds the silence from now on by ``seconds`` (e.g. shorter once a long wait to start is over)."""
        self.idle_timeout = seconds
        self._last = self._loop.time()
        if self._timer is not None:
            self._timer.cancel()
            self._timer = self._loop.call_later(seconds, self._check_idle)

    def cancel_deadline(self) -> None:
        """The handshake is done: no abort at the deadline."""
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    # ----- asyncio.Protocol -------------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        self.peer = transport.get_extra_info("peername")
        self._loop = asyncio.get_running_loop()
        self._last = self._loop.time()
        self._timer = self._loop.call_later(self.idle_timeout, self._check_idle)
        if self._deadline_spec is not None:
            self._deadline = self._loop.call_later(self._deadline_spec[0], self.abort, self._deadline_spec[1])
        if self._greeting:
            transport.write(self._greeting)  # type: ignore[attr-defined]

    def data_received(self, data: bytes) -> None:
        for payload in self._decoder.feed(data):
            if self._end is not None:  # a handler closed the connection: read no further
                return
            self._last = self._loop.time()  # a complete frame: bytes that trickle in do not count
            if self._on_frame is None:
                self._kept.append(payload)
            else:
                self._on_frame(payload)
        if self._decoder.error is not None and self._end is None:
            self.bad_frame = "oversized"
            self.abort(self._decoder.error)

    def eof_received(self) -> bool:
        return False  # close our end too

    def connection_lost(self, exc: Exception | None) -> None:
        self.cancel_deadline()
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._end is None:
            if exc is not None:
                self._end = f"{type(exc).__name__}: {exc}"
            elif self._decoder.pending:
                self.bad_frame = "truncated"
                self._end = f"truncated frame: the stream ended inside a frame ({self._decoder.pending} bytes of it)"
            else:
                self._end = "the connection closed"
        self._ended = True
        if self._on_end is not None:
            self._finish()

    # ----- writing and closing ----------------------------------------------------------

    def write(self, data: bytes) -> bool:
        """Sends ``data`` (whole frames); False when the connection is closing or was given up."""
        transport = self.transport
        if transport is None or transport.is_closing():
            return False
        transport.write(data)
        if transport.get_write_buffer_size() > self.max_buffer:
            self.abort(f"the peer does not read: more than {self.max_buffer} bytes wait to be sent")
            return False
        return True

    def abort(self, reason: str) -> None:
        """Closes the connection; ``on_end`` gets ``reason``."""
        if self._end is None:
            self._end = reason
        if self.transport is not None:
            self.transport.abort()

    def close(self, reason: str = "closed by this end") -> None:
        """Closes the connection after what was written is sent; ``on_end`` gets ``reason``."""
        if self._end is None:
            self._end = reason
        if self.transport is not None:
            self.transport.close()

    @property
    def last_frame(self) -> float:
        """The event loop's time of the last complete frame read (of the connection's start before any)."""
        return self._last

    @property
    def closing(self) -> bool:
        """Whether the connection is closing or closed."""
        return self.transport is None or self.transport.is_closing()

    # ----- internals --------------------------------------------------------------------

    def _check_idle(self) -> None:
        left = self._last + self.idle_timeout - self._loop.time()
        if left > 0:
            self._timer = self._loop.call_later(left, self._check_idle)
            return
        self._timer = None
        self.abort(f"no frame within {self.idle_timeout:g} s")

    def _finish(self) -> None:
        on_end, self._on_end = self._on_end, None
        if on_end is not None:
            on_end(self._end or "the connection closed")


def stderr_line(line: str) -> None:
    """The default log of every side of the tcp transport: one line on stderr."""
    print(line, file=sys.stderr, flush=True)


class RefusalLog:
    """What one side of the tcp transport refused or lost: kept as text, and logged.

    Call it with a line; :attr:`lines` holds them all.
    """

    def __init__(self, log: Callable[[str], None] = stderr_line) -> None:
        self.lines: list[str] = []
        self.log = log

    def __call__(self, line: str) -> None:
        self.lines.append(line)
        self.log(line)


def accept_handshake(
    connection: FrameConnection, *, who: str, on_first: Callable[[bytes, Callable[[str], None]], None],
    report: Callable[[str], None], on_end: Callable[[], None] | None = None,
) -> None:
    """Makes the first frame of a new incoming ``connection`` its caller's introduction.

    ``on_first(payload, refuse)`` decodes and checks it: it raises (``MessageError``,
    ``ValueError``) or calls ``refuse(reason)`` to refuse the caller, or hands the
    connection on (setting its own handlers). A refused connection is aborted; a refusal,
    or the end of the connection before it was handed on, is reported as
    ``"{who}: refused a connection from {peer}: {reason}"`` (once). ``on_end`` is called
    first when the connection ends before it was handed on.
    """
    refused: list[str] = []

    def refuse(reason: str) -> None:
        refused.append(reason)
        report(f"{who}: refused a connection from {connection.peer}: {reason}")
        connection.abort(reason)

    def on_frame(payload: bytes) -> None:
        try:
            on_first(payload, refuse)
        except (MessageError, ValueError, RecursionError) as exc:  # WireError is a MessageError
            refuse(str(exc))

    def ended(reason: str) -> None:
        if on_end is not None:
            on_end()
        if not refused:
            report(f"{who}: refused a connection from {connection.peer}: {reason}")

    connection.set_handlers(on_frame, ended)
