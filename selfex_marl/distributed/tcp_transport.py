"""A :class:`~selfex_marl.messaging.bus.Transport` over one TCP connection per chain neighbour.

Each agent process builds one :class:`TcpTransport` for its own agent and a
:class:`~selfex_marl.messaging.bus.MessageBus` over it, so the Mailbox's validation
(exact types, own sender, neighbours only, wire round trip) is the same as in-process.
Only 127.0.0.1 is used.

Connecting: every agent listens (:meth:`TcpTransport.listen`); the environment tells it
its neighbours' ports; the agent dials its higher-index neighbour and accepts its
lower-index one (:meth:`TcpTransport.connect`). A link starts with a ``PeerHello``
naming the caller; a connection that does not send one in time, or names an agent that is
not an expected neighbour, is refused and closed.

On a link, each frame is read whole (:func:`~selfex_marl.distributed.wire.read_frame_payload`)
and decoded with :func:`~selfex_marl.messaging.messages.message_from_bytes`. A payload
that is not a message, or a message with a sender or receiver other than the link's, is
refused (logged in :attr:`TcpTransport.errors`) and the link goes on; an oversized or
truncated frame leaves the stream inside a frame, so the link is closed and the neighbour
counted as lost.

Losing a neighbour: end of stream, a broken write, a frame error that desynchronises the
stream, no frame within ``idle_timeout``, or :meth:`TcpTransport.drop` (a neighbour that
stayed silent through a whole receive). A lost neighbour's connection is closed, so the
other end notices too; messages to it are dropped, not delivered and not logged, and
waiters on :meth:`TcpTransport.loss_signal` are woken.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable, Collection, Mapping

from selfex_marl.distributed.wire import (
    IdleWatch, PeerHello, WireError, decode_peer_hello, drain, encode, read_frame_payload, read_payload,
)
from selfex_marl.messaging.bus import BusClosed, Inbox, TopologyError
from selfex_marl.messaging.framing import DEFAULT_MAX_SIZE, FrameError, encode_frame
from selfex_marl.messaging.messages import Message, MessageError, message_from_bytes

HOST = "127.0.0.1"


class PeerTimeout(TimeoutError):
    """A neighbour did not connect, or did not introduce itself, in time."""


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class TcpTransport:
    """Moves messages between this process's agent and its neighbours over TCP.

    Args:
        agent: id of the agent that lives in this process.
        max_frame: largest accepted payload, in bytes.
        handshake_timeout: seconds a new connection has to send its ``PeerHello``.
        idle_timeout: seconds a link may stay without a frame before it counts as lost.
        write_timeout: seconds a write may wait for the socket to drain.
        record: keep every message written for :meth:`take_sent`.
        log: where refusals and losses are reported, one line each (stderr by default).
    """

    def __init__(
        self, agent: str, *, max_frame: int = DEFAULT_MAX_SIZE, handshake_timeout: float = 5.0,
        idle_timeout: float = 300.0, write_timeout: float = 5.0, record: bool = False,
        log: Callable[[str], None] = _stderr,
    ) -> None:
        self.agent = agent
        self.max_frame = max_frame
        self.handshake_timeout = handshake_timeout
        self.idle_timeout = idle_timeout
        self.write_timeout = write_timeout
        self.errors: list[str] = []
        """Every refused connection or frame, and every lost link, as text."""
        self._log = log
        self._record = record
        self._inbox = Inbox(agent)
        self._writers: dict[str, asyncio.StreamWriter] = {}
        self._readers: dict[str, asyncio.Task] = {}
        self._expected: dict[str, asyncio.Future[None]] = {}
        self._lost: dict[str, str] = {}
        self._loss = asyncio.Event()
        self._sent: list[Message] = []
        self._outgoing: dict[str, list[bytes]] = {}
        self._flush_scheduled = False
        self._server: asyncio.Server | None = None
        self._handshakes: set[asyncio.Task] = set()
        self._accepting = asyncio.Event()  # set once connect() knows whom to expect
        self._closed: str | None = None

    # ----- the Transport protocol -------------------------------------------------------

    def inbox(self, agent: str) -> Inbox:
        """Returns the inbox of this process's agent.

        Raises:
            TopologyError: ``agent`` lives in another process.
        """
        if agent != self.agent:
            raise TopologyError(f"the inbox of {agent} is not in this process (it holds {self.agent})")
        return self._inbox

    async def deliver(self, message: Message) -> None:
        """Queues ``message`` as one frame on its receiver's connection.

        The frames queued before the agent next waits go out together, one write per
        link (a round's Stimulation and Suppression to a neighbour cost one wake-up of
        that neighbour, not two). A message to a lost neighbour is dropped: that
        neighbour is gone for good.

        Raises:
            BusClosed: the transport was closed.
            TopologyError: the receiver is not a connected neighbour.
        """
        if self._closed is not None:
            raise BusClosed(self._closed)
        receiver = message.receiver
        if receiver in self._lost:
            return
        writer = self._writers.get(receiver)
        if writer is None:
            raise TopologyError(f"{self.agent} has no link to {receiver!r}")
        self._outgoing.setdefault(receiver, []).append(encode_frame(message))
        if not self._flush_scheduled:
            self._flush_scheduled = True
            asyncio.get_running_loop().call_soon(self._flush)
        if self._record:
            self._sent.append(message)
        if writer.transport.get_write_buffer_size() > self.max_frame:  # the neighbour is not reading
            try:
                await drain(writer, self.write_timeout)
            except (ConnectionError, OSError) as exc:
                self._mark_lost(receiver, f"write failed: {type(exc).__name__}: {exc}")
            except TimeoutError:
                self._mark_lost(receiver, f"write did not drain within {self.write_timeout:g} s")

    def _flush(self) -> None:
        """Writes every queued frame, one write per link."""
        self._flush_scheduled = False
        outgoing, self._outgoing = self._outgoing, {}
        for receiver, frames in outgoing.items():
            writer = self._writers[receiver]
            if receiver in self._lost or writer.is_closing():
                continue
            try:
                writer.write(b"".join(frames))
            except (ConnectionError, OSError) as exc:
                self._mark_lost(receiver, f"write failed: {type(exc).__name__}: {exc}")

    def close(self, reason: str) -> None:
        """Closes the inbox with ``reason``, every link and the listener."""
        if self._closed is None:
            self._closed = reason
        self._inbox.close(reason)
        if self._server is not None:
            self._server.close()
        for task in (*self._readers.values(), *self._handshakes):
            task.cancel()
        for writer in self._writers.values():
            writer.close()
        for future in self._expected.values():
            if not future.done():
                future.cancel()

    # ----- connecting -------------------------------------------------------------------

    async def listen(self) -> int:
        """Starts the neighbour listener on 127.0.0.1; returns its port."""
        self._server = await asyncio.start_server(self._on_connection, HOST, 0)
        return self._server.sockets[0].getsockname()[1]

    async def connect(self, dial: Mapping[str, int], accept: Collection[str], timeout: float) -> None:
        """Dials the neighbours in ``dial`` (id -> port) and waits for those in ``accept``.

        Stops the listener once every link is up.

        Raises:
            PeerTimeout: a neighbour could not be reached, or did not call, within ``timeout``.
        """
        loop = asyncio.get_running_loop()
        for neighbour in accept:
            self._expected[neighbour] = loop.create_future()
        self._accepting.set()
        try:
            async with asyncio.timeout(timeout):
                for neighbour, port in dial.items():
                    while True:
                        try:
                            reader, writer = await asyncio.open_connection(HOST, port)
                            break
                        except ConnectionRefusedError:  # bounded by the timeout around us
                            await asyncio.sleep(0.05)
                    writer.write(encode(PeerHello(self.agent)))
                    await writer.drain()
                    self._attach(neighbour, reader, writer)
                if self._expected:  # wait() does not cancel them on the timeout, unlike gather()
                    await asyncio.wait(list(self._expected.values()))
        except TimeoutError:
            missing = sorted([n for n in dial if n not in self._writers]
                             + [n for n, f in self._expected.items() if not f.done()])
            raise PeerTimeout(
                f"{self.agent}: neighbour(s) {missing} did not connect within {timeout:g} s"
            ) from None
        finally:
            if self._server is not None:
                self._server.close()

    async def _on_connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        self._handshakes.add(task)
        peer = writer.get_extra_info("peername")
        try:
            payload = await read_payload(reader, max_size=self.max_frame, timeout=self.handshake_timeout)
            if payload is None:
                raise WireError("the connection closed before its PeerHello")
            hello = decode_peer_hello(payload)
            try:  # a neighbour may call before our own Setup arrived
                async with asyncio.timeout(self.handshake_timeout):
                    await self._accepting.wait()
            except TimeoutError:
                raise WireError(f"{self.agent} was not ready to accept {hello.agent!r} within "
                                f"{self.handshake_timeout:g} s") from None
            future = self._expected.get(hello.agent)
            if future is None or future.done():
                raise WireError(f"{hello.agent!r} is not an expected neighbour of {self.agent} (or is linked already)")
        except (FrameError, MessageError) as exc:
            self._refuse(f"{self.agent}: refused a connection from {peer}: {exc}")
            writer.close()
            return
        except asyncio.CancelledError:  # closed first; Python 3.11 would log a cancelled handler
            writer.close()
            return
        finally:
            self._handshakes.discard(task)
        self._attach(hello.agent, reader, writer)
        future.set_result(None)

    def _attach(self, neighbour: str, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers[neighbour] = writer
        self._readers[neighbour] = asyncio.create_task(self._read(neighbour, reader, writer),
                                                       name=f"{self.agent}<-{neighbour}")

    # ----- reading ----------------------------------------------------------------------

    async def _read(self, neighbour: str, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Puts every message from ``neighbour`` into the inbox until the link ends."""
        watch = IdleWatch(writer, self.idle_timeout, lambda: self._mark_lost(
            neighbour, f"no frame within {self.idle_timeout:g} s"))
        try:
            await self._read_frames(neighbour, reader, watch)
        finally:
            watch.stop()

    async def _read_frames(self, neighbour: str, reader: asyncio.StreamReader, watch: IdleWatch) -> None:
        while self._closed is None:
            try:
                payload = await read_frame_payload(reader, max_size=self.max_frame)
                watch.touch()
            except FrameError as exc:  # too large, truncated or timed out: the stream is inside a frame
                self._refuse(f"{self.agent}: refused a frame from {neighbour}: {exc}; closing the link")
                self._mark_lost(neighbour, str(exc))
                return
            except (ConnectionError, OSError) as exc:
                self._mark_lost(neighbour, f"{type(exc).__name__}: {exc}")
                return
            if payload is None:
                self._mark_lost(neighbour, "the connection closed")
                return
            try:
                message = message_from_bytes(payload)
                if message.sender != neighbour or message.receiver != self.agent:
                    raise MessageError(
                        f"a {message.TYPE} from {message.sender} to {message.receiver} on the link "
                        f"{neighbour} -> {self.agent}"
                    )
                self._inbox.put(message)
            except BusClosed:
                return
            except (MessageError, ValueError, TypeError) as exc:  # a whole frame was read: the link goes on
                self._refuse(f"{self.agent}: refused a frame from {neighbour}: {exc}")

    def _refuse(self, line: str) -> None:
        self.errors.append(line)
        self._log(line)

    # ----- losses -----------------------------------------------------------------------

    @property
    def lost(self) -> dict[str, str]:
        """Neighbour id -> why its link was lost, in the order they were lost."""
        return dict(self._lost)

    def loss_signal(self) -> asyncio.Event:
        """Returns an event set at the next loss of a link (fetch it before checking :attr:`lost`)."""
        return self._loss

    def drop(self, neighbour: str, reason: str) -> None:
        """Gives up the link to ``neighbour`` and closes it, so the other end notices too."""
        self._mark_lost(neighbour, reason)

    def _mark_lost(self, neighbour: str, reason: str) -> None:
        if neighbour in self._lost or self._closed is not None:
            return
        self._lost[neighbour] = reason
        # not logged here: links also end when neighbours exit at the end of a run; the
        # agent reports the neighbours it actually drops with its interval report
        self.errors.append(f"{self.agent}: lost the link to {neighbour}: {reason}")
        writer = self._writers.get(neighbour)
        if writer is not None:
            writer.close()
        reader = self._readers.get(neighbour)
        if reader is not None and reader is not asyncio.current_task():
            reader.cancel()
        self._loss.set()
        self._loss = asyncio.Event()

    # ----- logging ----------------------------------------------------------------------

    def take_sent(self) -> tuple[Message, ...]:
        """Returns and forgets the messages written since the last call (when recording)."""
        sent, self._sent = tuple(self._sent), []
        return sent
