"""A :class:`~selfex_marl.messaging.bus.Transport` over one TCP connection per chain neighbour.

Each agent process builds one :class:`TcpTransport` for its own agent and a
:class:`~selfex_marl.messaging.bus.MessageBus` over it, so the Mailbox's validation
(exact types, own sender, neighbours only, wire round trip) is the same as in-process.
A spawned agent uses 127.0.0.1 in plaintext; a unit that joined from another host
listens on its own address, over TLS (:mod:`~selfex_marl.distributed.tls`).

Connecting: every agent listens (:meth:`TcpTransport.listen`); the environment tells it
where its neighbours listen; the agent dials its higher-index neighbour and accepts its
lower-index one (:meth:`TcpTransport.connect`). The listener greets the caller with a
``Challenge``, the caller checks it and answers with a ``PeerHello`` naming itself, with
the proof over that nonce (:mod:`~selfex_marl.distributed.handshake`); a connection that
does not answer within ``handshake_timeout``, names an agent that is not an expected
neighbour, or has no valid proof, is refused and closed.

On a link (a :class:`~selfex_marl.distributed.connection.FrameConnection`), each frame is
decoded with its :class:`~selfex_marl.messaging.schema.MessageSet` as it arrives and
put into the agent's inbox, except a ``KeepAlive`` (:meth:`TcpTransport.keep_alive`),
which only makes the link's :meth:`TcpTransport.heard` recent: it is no message, so the
bus never sees it and no record holds it. A payload that is not a message, or a message with a sender
or receiver other than the link's, is refused (logged in :attr:`TcpTransport.errors`) and
the link goes on; an oversized frame leaves the stream inside a frame, so the link is
closed and the neighbour counted as lost.

Losing a neighbour: end of stream, a frame error that desynchronises the stream, no frame
within ``idle_timeout``, a peer that does not read, or :meth:`TcpTransport.drop` (a
neighbour whose link stayed silent while the agent waited for its messages). A lost neighbour's connection is
closed, so the other end notices too; messages to it are dropped, not delivered and not
logged, and the callbacks registered with :meth:`TcpTransport.on_loss` are called.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Collection, Mapping

from selfex_marl.distributed.auth import matches, peer_proof
from selfex_marl.distributed.connection import (
    FrameConnection,
    RefusalLog,
    accept_handshake,
    stderr_line,
)
from selfex_marl.distributed.handshake import await_challenge, dial, greeting
from selfex_marl.distributed.tls import Tls
from selfex_marl.distributed import tls_transport
from selfex_marl.distributed.wire import KeepAlive, PeerHello, decode_peer_hello, encode, is_keep_alive
from selfex_marl.messaging.bus import BusClosed, Inbox, TopologyError
from selfex_marl.messaging.framing import DEFAULT_MAX_SIZE, encode_payload
from selfex_marl.messaging.messages import SELFEX_MESSAGES, Message, MessageError
from selfex_marl.messaging.schema import MessageSet

HOST = "127.0.0.1"
_KEEP_ALIVE = encode(KeepAlive())


class PeerTimeout(TimeoutError):
    """A neighbour did not connect, or did not introduce itself, in time."""


class TcpTransport:
    """Moves messages between this process's agent and its neighbours over TCP.

    Args:
        agent: id of the agent that lives in this process.
        secret: the run's secret (:mod:`~selfex_marl.distributed.auth`): a neighbour link is
            made only with its proof, both ways round.
        messages: the controller's message types: a frame of any other type is refused.
        max_frame: largest accepted payload, in bytes.
        handshake_timeout: seconds a new connection has to send its ``PeerHello`` (and,
            if it calls before this agent knows its neighbours, to be accepted).
        idle_timeout: seconds a link may stay without a frame before it counts as lost.
        record: keep every message sent for :meth:`take_sent`.
        log: where refusals are reported, one line each (stderr by default).
        tls: listen and dial over TLS (None: plaintext, on 127.0.0.1 only).
    """

    def __init__(
        self, agent: str, secret: bytes, *, messages: MessageSet = SELFEX_MESSAGES,
        max_frame: int = DEFAULT_MAX_SIZE, handshake_timeout: float = 5.0, idle_timeout: float = 300.0,
        record: bool = False, log: Callable[[str], None] = stderr_line, tls: Tls | None = None,
    ) -> None:
        self.agent = agent
        self._secret = secret
        self._tls = tls
        self._binding = "" if tls is None else tls.own_binding
        self.max_frame = max_frame
        self.handshake_timeout = handshake_timeout
        self.idle_timeout = idle_timeout
        self._refuse = RefusalLog(log)
        self.errors = self._refuse.lines
        """Every refused connection or frame, and every lost link, as text."""
        self._record = record
        self._messages = messages
        self._inbox = Inbox(agent, messages)
        self._links: dict[str, FrameConnection] = {}
        self._expected: dict[str, asyncio.Future[None]] | None = None  # None until connect() knows them
        self._early: list[tuple[FrameConnection, str, PeerHello, Callable[[str], None]]] = []  # before connect()
        self._handshaking: set[FrameConnection] = set()
        self._lost: dict[str, str] = {}
        self._loss_callbacks: list[Callable[[], None]] = []
        self._sent: list[Message] = []
        self._outgoing: dict[str, list[bytes]] = {}
        self._flush_scheduled = False
        self._server: asyncio.Server | tls_transport.TlsServer | None = None
        self._closed: str | None = None

    def configure(self, messages: MessageSet, record: bool) -> None:
        """Sets the message types and recording, once the run's ``Setup`` named them (before :meth:`connect`)."""
        self._messages, self._record = messages, record
        self._inbox = Inbox(self.agent, messages)

    def _connection(self) -> FrameConnection:
        return FrameConnection(max_size=self.max_frame, idle_timeout=self.idle_timeout)

    # ----- the Transport protocol -------------------------------------------------------

    def inbox(self, agent: str) -> Inbox:
        """Returns the inbox of this process's agent.

        Raises:
            TopologyError: ``agent`` lives in another process.
        """
        if agent != self.agent:
            raise TopologyError(f"the inbox of {agent} is not in this process (it holds {self.agent})")
        return self._inbox

    async def deliver(self, message: Message, payload: bytes) -> None:
        """Queues ``payload`` (the bytes of ``message``) as one frame on its receiver's connection.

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
        if receiver not in self._links:
            raise TopologyError(f"{self.agent} has no link to {receiver!r}")
        self._outgoing.setdefault(receiver, []).append(encode_payload(payload))
        if not self._flush_scheduled:
            self._flush_scheduled = True
            asyncio.get_running_loop().call_soon(self._flush)
        if self._record:
            self._sent.append(message)

    def _flush(self) -> None:
        """Writes every queued frame, one write per link."""
        self._flush_scheduled = False
        outgoing, self._outgoing = self._outgoing, {}
        for receiver, frames in outgoing.items():
            if receiver not in self._lost:
                self._links[receiver].write(b"".join(frames))  # a link that fails reports its end itself

    def keep_alive(self) -> None:
        """Writes a ``KeepAlive`` on every link not lost: this agent is alive, waiting for messages."""
        for neighbour, connection in self._links.items():
            if neighbour not in self._lost:
                connection.write(_KEEP_ALIVE)

    def heard(self, neighbour: str) -> float:
        """The event loop's time of the last frame from ``neighbour`` (a message or a ``KeepAlive``)."""
        return self._links[neighbour].last_frame

    def close(self, reason: str) -> None:
        """Closes the inbox with ``reason``, every link and the listener."""
        if self._closed is None:
            self._closed = reason
        self._inbox.close(reason)
        if self._server is not None:
            self._server.close()
        for connection in (*self._links.values(), *self._handshaking, *(e[0] for e in self._early)):
            connection.close(reason)
        for future in (self._expected or {}).values():
            if not future.done():
                future.cancel()

    # ----- connecting -------------------------------------------------------------------

    async def listen(self, host: str = HOST, port: int = 0) -> int:
        """Starts the neighbour listener on ``host:port`` (0: any free port); returns its port."""
        self._server = await tls_transport.listen(self._accepted, host, port,
                                                  None if self._tls is None else self._tls.server, self.handshake_timeout)
        return self._server.sockets[0].getsockname()[1]

    async def connect(self, to_dial: Mapping[str, tuple[str, int]], accept: Collection[str], timeout: float) -> None:
        """Dials the neighbours in ``to_dial`` (id -> (host, port)) and waits for those in ``accept``.

        Stops the listener once every link is up.

        Raises:
            PeerTimeout: a neighbour could not be reached, or did not call, within ``timeout``.
        """
        loop = asyncio.get_running_loop()
        self._expected = {neighbour: loop.create_future() for neighbour in accept}
        early, self._early = self._early, []
        for connection, nonce, hello, refuse in early:
            self._on_hello(connection, nonce, hello, refuse)
        client = None if self._tls is None else self._tls.client
        try:
            async with asyncio.timeout(timeout):
                for neighbour, (host, port) in to_dial.items():
                    connection = await dial(host, port, self._connection, client, timeout)
                    nonce, binding = await await_challenge(connection, self._secret, timeout, neighbour)
                    proof = peer_proof(self._secret, nonce, binding, self.agent, neighbour)
                    connection.write(encode(PeerHello(self.agent, proof)))
                    self._attach(neighbour, connection)
                if self._expected:  # wait() does not cancel them on the timeout, unlike gather()
                    await asyncio.wait(list(self._expected.values()))
        except TimeoutError:
            missing = sorted([n for n in to_dial if n not in self._links]
                             + [n for n, f in self._expected.items() if not f.done()])
            raise PeerTimeout(f"{self.agent}: neighbour(s) {missing} did not connect within {timeout:g} s") from None
        finally:
            if self._server is not None:
                self._server.close()

    def _accepted(self) -> FrameConnection:
        """A new incoming connection: it has ``handshake_timeout`` to say who it is and be linked."""
        nonce, challenge = greeting(self._secret, self._binding)
        connection = FrameConnection(
            max_size=self.max_frame, idle_timeout=self.idle_timeout, greeting=challenge,
            deadline=(self.handshake_timeout, f"not linked within {self.handshake_timeout:g} s"),
        )
        self._handshaking.add(connection)

        def on_first(payload: bytes, refuse: Callable[[str], None]) -> None:
            hello = decode_peer_hello(payload)
            if self._expected is None:  # a neighbour may call before our own Setup arrived
                connection.hold()  # its later frames wait for connect()
                self._early.append((connection, nonce, hello, refuse))
            else:
                self._on_hello(connection, nonce, hello, refuse)

        def on_end() -> None:
            self._handshaking.discard(connection)
            self._early = [e for e in self._early if e[0] is not connection]

        accept_handshake(connection, who=self.agent, on_first=on_first, report=self._refuse, on_end=on_end)
        return connection

    def _on_hello(self, connection: FrameConnection, nonce: str, hello: PeerHello,
                  refuse: Callable[[str], None]) -> None:
        future = self._expected.get(hello.agent)
        if future is None or future.done():
            refuse(f"{hello.agent!r} is not an expected neighbour of {self.agent} (or is linked already)")
            return
        if not matches(peer_proof(self._secret, nonce, self._binding, hello.agent, self.agent), hello.proof):
            refuse(f"a PeerHello as {hello.agent!r} without proof of this run's secret")
            return
        connection.cancel_deadline()
        self._handshaking.discard(connection)
        self._attach(hello.agent, connection)
        future.set_result(None)

    def _attach(self, neighbour: str, connection: FrameConnection) -> None:
        self._links[neighbour] = connection
        connection.set_handlers(lambda payload: self._on_message(neighbour, payload),
                                lambda reason: self._mark_lost(neighbour, reason))

    # ----- reading ----------------------------------------------------------------------

    def _on_message(self, neighbour: str, payload: bytes) -> None:
        """Puts one frame from ``neighbour`` into the inbox, or refuses it (the link goes on); skips a ``KeepAlive``."""
        try:
            if is_keep_alive(payload):
                return
            message = self._messages.from_bytes(payload)
            if message.sender != neighbour or message.receiver != self.agent:
                raise MessageError(
                    f"a {message.TYPE} from {message.sender} to {message.receiver} on the link "
                    f"{neighbour} -> {self.agent}"
                )
            self._inbox.put(message)
        except BusClosed:
            pass
        except (MessageError, ValueError, TypeError) as exc:
            self._refuse(f"{self.agent}: refused a frame from {neighbour}: {exc}")

    # ----- losses -----------------------------------------------------------------------

    @property
    def lost(self) -> dict[str, str]:
        """Neighbour id -> why its link was lost, in the order they were lost."""
        return dict(self._lost)

    def on_loss(self, callback: Callable[[], None]) -> Callable[[], None]:
        """Calls ``callback()`` at every later loss of a link; returns what unregisters it."""
        self._loss_callbacks.append(callback)
        return lambda: self._loss_callbacks.remove(callback)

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
        if self._links[neighbour].bad_frame == "oversized":
            self._refuse(f"{self.agent}: refused a frame from {neighbour}: {reason}; closing the link")
        self._links[neighbour].abort(reason)
        for callback in list(self._loss_callbacks):
            callback()

    # ----- logging ----------------------------------------------------------------------

    def take_sent(self) -> tuple[Message, ...]:
        """Returns and forgets the messages sent since the last call (when recording)."""
        sent, self._sent = tuple(self._sent), []
        return sent
