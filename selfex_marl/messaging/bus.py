"""The asyncio message bus between chain neighbours (``docs/decentralisation.md``).

Each agent holds exactly one :class:`Mailbox`, from :meth:`MessageBus.mailbox`. It can
send only a message of a type its controller declared (a
:class:`~selfex_marl.messaging.schema.MessageSet`; SelfEx's is
:data:`~selfex_marl.messaging.messages.SELFEX_MESSAGES`, ``Stimulation`` and
``Suppression``), exact types, naming itself as the sender and a chain neighbour as the
receiver, and receive the messages of one interval and round in an order that does not
depend on scheduling.

Layers, from the agent down:

* :class:`Mailbox` validates every send (type, sender, topology, wire form, size) *before*
  anything is delivered, and sorts what it receives.
* :class:`MessageBus` owns the topology, the transport, the recording and the closing.
* :class:`Transport` moves a validated message into the receiver's :class:`Inbox`.
  :class:`InProcessTransport` does it with a dict of inboxes; a socket transport (one
  agent per process, frames from :mod:`selfex_marl.messaging.framing`) implements the
  same three methods, so the Mailbox API and the validation stay the same over it.
* :class:`Inbox` keeps the messages of one agent by (interval, round) until asked for.

Isolation: none of these objects references an agent, a lymphnode, an event loop, a task
or an exception object; only ids, the topology and messages (plain values decoded from
their bytes, never the sender's object). A waiting receive is woken through a weak
reference to a transient future, so walking ``gc.get_referents`` from one agent cannot
reach another agent's task or state through the bus.
"""

from __future__ import annotations

import asyncio
import math
import weakref
from collections import Counter
from collections.abc import Sequence
from typing import Protocol

from selfex_marl.messaging.errors import MessageError
from selfex_marl.messaging.messages import SELFEX_MESSAGES
from selfex_marl.messaging.schema import MessageSet, WireMessage, message_format

Message = WireMessage


class TopologyError(MessageError):
    """A bad chain, an unknown agent id, or a message to an agent that is not a chain neighbour."""


class DeliveryTimeout(TimeoutError):
    """A receive did not get all its messages within the bus timeout.

    Attributes:
        agent: id of the waiting agent.
        interval: the interval it waited for.
        round: the round it waited for.
        expected: how many messages it waited for.
        arrived: ``(sender, type name)`` of the messages that did arrive, sorted.
    """

    def __init__(
        self,
        agent: str,
        interval: int,
        round: str | None,
        expected: int,
        arrived: tuple[tuple[str, str], ...],
        timeout: float,
    ) -> None:
        got = ", ".join(f"{kind} from {sender}" for sender, kind in arrived) or "nothing"
        super().__init__(
            f"{agent} waited {timeout:g} s for {expected} message(s) of interval {interval} "
            f"round {round!r}; {len(arrived)} arrived: {got}"
        )
        self.agent, self.interval, self.round = agent, interval, round
        self.expected, self.arrived = expected, arrived


class BusClosed(RuntimeError):
    """The bus was closed, or failed because an agent crashed; no message moves any more."""


def _closed_reason(agent: str | None, exc: BaseException | None) -> str:
    """Returns the text every later receive and send raises with.

    Only text is kept: holding ``exc`` would hold its traceback, hence the failed
    agent's frames and lymphnode.
    """
    if agent is None:
        return "bus closed"
    return f"bus closed because {agent} failed: {type(exc).__name__}: {exc}"


class ChainTopology:
    """A chain of agents where agent ``i`` talks only to agents ``i - 1`` and ``i + 1``.

    Args:
        agents: agent ids in chain order, e.g. ``("unit_0", "unit_1", "unit_2")``.

    Raises:
        TopologyError: no agents, an id that is not a non-empty string, or a duplicate.
    """

    def __init__(self, agents: Sequence[str]) -> None:
        agents = tuple(agents)
        if not agents:
            raise TopologyError("a chain needs at least one agent")
        for agent in agents:
            if not isinstance(agent, str) or not agent:
                raise TopologyError(f"agent ids must be non-empty strings, got {agent!r}")
        duplicates = sorted({a for a in agents if agents.count(a) > 1})
        if duplicates:
            raise TopologyError(f"duplicate agent ids in the chain: {duplicates}")
        self.agents: tuple[str, ...] = agents
        """Agent ids in chain order."""
        self._index = {agent: i for i, agent in enumerate(agents)}

    def index(self, agent: str) -> int:
        """Returns the position of ``agent`` in the chain (0 at one end).

        Raises:
            TopologyError: ``agent`` is not in the chain.
        """
        try:
            return self._index[agent]
        except (KeyError, TypeError):
            raise TopologyError(f"unknown agent {agent!r}; the chain is {list(self.agents)}") from None

    def neighbours(self, agent: str) -> tuple[str, ...]:
        """Returns the chain neighbours of ``agent`` in chain order (one at an end, none alone).

        Raises:
            TopologyError: ``agent`` is not in the chain.
        """
        i = self.index(agent)
        return self.agents[max(i - 1, 0) : i] + self.agents[i + 1 : i + 2]

    def __repr__(self) -> str:
        return f"ChainTopology({list(self.agents)!r})"


def _message_key(messages: MessageSet, message: Message) -> tuple[int, int]:
    """Returns the position of a message's (interval, round) in the exchange (e.g. signal before amounts)."""
    return message.interval, messages.round_of(message)  # type: ignore[attr-defined]


class Inbox:
    """The messages addressed to one agent, kept by (interval, round) until received.

    Every transport delivers through :meth:`put`, so its refusals hold over every
    transport. An inbox is received from in order: once (interval, round) was received,
    a message for it or an earlier round is refused as late.

    Args:
        owner: id of the agent the inbox belongs to.
        messages: the message types of the controller (their rounds fix the order).
    """

    def __init__(self, owner: str, messages: MessageSet = SELFEX_MESSAGES) -> None:
        self.owner = owner
        self.messages = messages
        self._pending: dict[tuple[int, int], dict[tuple[str, str], Message]] = {}
        self._received: tuple[int, int] | None = None
        self._waiter: weakref.ref[asyncio.Future[None]] | None = None
        self._closed: str | None = None

    def put(self, message: Message) -> None:
        """Keeps ``message`` and wakes the receive waiting for it.

        Raises:
            BusClosed: the inbox was closed.
            MessageError: a second message of this type from this sender for the same
                interval and round, or one for a round this inbox has already received.
        """
        if self._closed is not None:
            raise BusClosed(self._closed)
        key = _message_key(self.messages, message)
        slot = (message.sender, message.TYPE)
        if self._received is not None and key <= self._received:
            raise MessageError(
                f"{message.sender} -> {self.owner}: late {message.TYPE} for interval "
                f"{message.interval} round {self._round(message)!r}; {self.owner} has already received it"
            )
        batch = self._pending.setdefault(key, {})
        if slot in batch:
            raise MessageError(
                f"{message.sender} -> {self.owner}: second {message.TYPE} for interval "
                f"{message.interval} round {self._round(message)!r}"
            )
        batch[slot] = message
        self._wake()

    def discard(self, sender: str) -> int:
        """Forgets every pending message from ``sender``, a neighbour whose link was lost.

        Its messages then no longer count towards a receive, whose count the owner lowers.

        Returns:
            How many messages were dropped.
        """
        dropped = 0
        for key in list(self._pending):
            batch = self._pending[key]
            for slot in [s for s in batch if s[0] == sender]:
                del batch[slot]
                dropped += 1
            if not batch:
                del self._pending[key]
        return dropped

    def close(self, reason: str) -> None:
        """Makes the pending and every later :meth:`take` and :meth:`put` raise :class:`BusClosed`."""
        if self._closed is None:
            self._closed = reason
        self._wake()

    def _round(self, message: Message) -> str | None:
        return getattr(message, "round", None)

    async def take(self, interval: int, round: str | None, count: int, timeout: float) -> list[Message]:
        """Waits until ``count`` messages of (interval, round) arrived and removes them.

        Returns:
            The messages, in arrival order.

        Raises:
            BusClosed: the inbox is or gets closed.
            DeliveryTimeout: fewer than ``count`` arrived within ``timeout`` seconds; they
                stay in the inbox.
            MessageError: the round was received already, an earlier round holds messages
                never received, or more than ``count`` arrived.
            RuntimeError: another receive on this inbox is pending.
        """
        key = interval, self.messages.round_index(round)
        self._check_order(key, interval, round)
        if self._waiter is not None:
            raise RuntimeError(f"{self.owner} has a receive pending already")
        try:
            async with asyncio.timeout(timeout):
                while self._closed is None and len(self._pending.get(key, ())) < count:
                    waiter = asyncio.get_running_loop().create_future()
                    self._waiter = weakref.ref(waiter)
                    try:
                        await waiter
                    finally:
                        self._waiter = None
        except TimeoutError:
            arrived = tuple(sorted(self._pending.get(key, {})))
            raise DeliveryTimeout(self.owner, interval, round, count, arrived, timeout) from None
        if self._closed is not None:
            raise BusClosed(self._closed)
        batch = self._pending.pop(key, {})
        self._received = key
        if len(batch) > count:
            raise MessageError(
                f"{self.owner} expected {count} message(s) of interval {interval} round "
                f"{round!r}, got {len(batch)}: {sorted(batch)}"
            )
        return list(batch.values())

    def _check_order(self, key: tuple[int, int], interval: int, round: str | None) -> None:
        """Raises unless the inbox is open, ``key`` follows the last round received, and no
        earlier round holds messages never received."""
        if self._closed is not None:
            raise BusClosed(self._closed)
        if self._received is not None and key <= self._received:
            raise MessageError(
                f"{self.owner} already received up to interval {self._received[0]} round "
                f"{self.messages.round_name(self._received[1])!r}; cannot receive interval {interval} round {round!r}"
            )
        skipped = sorted(k for k in self._pending if k < key)
        if skipped:
            rounds = [f"interval {i} round {self.messages.round_name(r)!r}" for i, r in skipped]
            raise MessageError(f"{self.owner} never received the messages of {', '.join(rounds)}")

    def _wake(self) -> None:
        waiter = self._waiter() if self._waiter is not None else None
        if waiter is not None and not waiter.done():
            waiter.set_result(None)


class Transport(Protocol):
    """How a validated message reaches the :class:`Inbox` of its receiver.

    The seam for a socket transport (:class:`~selfex_marl.distributed.tcp_transport.TcpTransport`):
    each process builds the :class:`Inbox` of its own agent, ``deliver`` writes the
    message as a length-prefixed frame to the receiver's connection, and each connection
    puts every frame it reads into the local inbox. Validation happens before ``deliver``
    and in :meth:`Inbox.put`, so it is the same over every transport.
    """

    def inbox(self, agent: str) -> Inbox:
        """Returns the inbox of ``agent``, which must live in this process."""
        ...

    async def deliver(self, message: Message, payload: bytes) -> None:
        """Puts ``message`` into the inbox of ``message.receiver``; ``payload`` is its bytes,
        encoded once by :meth:`Mailbox.send`, for a transport that writes them.

        Raises:
            BusClosed: the transport was closed.
            MessageError: the receiver's inbox refused the message (see :meth:`Inbox.put`).
        """
        ...

    def close(self, reason: str) -> None:
        """Stops delivery and closes every local inbox with ``reason``."""
        ...


class InProcessTransport:
    """Delivers by putting the message straight into the receiver's inbox (one event loop).

    Args:
        agents: ids of all agents; each gets an inbox.
        messages: the message types of the controller.
    """

    def __init__(self, agents: Sequence[str], messages: MessageSet = SELFEX_MESSAGES) -> None:
        self._inboxes = {agent: Inbox(agent, messages) for agent in agents}

    def inbox(self, agent: str) -> Inbox:
        """Returns the inbox of ``agent``."""
        return self._inboxes[agent]

    async def deliver(self, message: Message, payload: bytes) -> None:
        """Puts ``message`` into the inbox of its receiver (see :meth:`Inbox.put`)."""
        self._inboxes[message.receiver].put(message)

    def close(self, reason: str) -> None:
        """Closes every inbox with ``reason``."""
        for inbox in self._inboxes.values():
            inbox.close(reason)


class Mailbox:
    """The only handle an agent holds on the bus: send to neighbours, receive from them.

    Obtain it with :meth:`MessageBus.mailbox`; one per agent.
    """

    def __init__(self, bus: MessageBus, agent: str) -> None:
        self._bus = bus
        self._inbox = bus.transport.inbox(agent)
        self.agent = agent
        """Id of the owner."""
        self.neighbours: tuple[str, ...] = bus.topology.neighbours(agent)
        """Ids of the owner's chain neighbours, in chain order."""

    async def send(self, message: Message) -> None:
        """Sends ``message`` to ``message.receiver``.

        Everything is checked before anything is delivered; a refused message reaches
        nobody. The receiver gets a copy decoded from the message's bytes, never the
        sender's object.

        Raises:
            MessageError: ``message`` is not exactly one of the declared types, names
                another sender, does not survive a round trip through bytes, is longer
                than its type's ``MAX_BYTES``, or the receiver's inbox refused it
                (duplicate or late).
            TopologyError: the receiver is unknown, the sender itself, or not a neighbour.
            BusClosed: the bus was closed or failed.
        """
        try:
            await self._bus._deliver(*self._check(message))
        except MessageError as exc:
            self._bus._refused.append(str(exc))
            raise

    def _check(self, message: Message) -> tuple[Message, bytes]:
        """Returns the wire copy of ``message`` and its bytes, or raises why it may not be sent."""
        receiver = getattr(message, "receiver", None)
        messages = self._bus.messages
        if type(message) not in messages.types:
            raise MessageError(
                f"{self.agent} -> {receiver!r}: refused a {type(message).__qualname__}; only the "
                f"declared message types ({messages.describe()}; exact types) may cross between agents"
            )
        if message.sender != self.agent:
            raise MessageError(
                f"{self.agent} -> {receiver!r}: refused a {message.TYPE} naming "
                f"{message.sender!r} as its sender"
            )
        if receiver not in self.neighbours:
            if receiver == self.agent:
                why = "an agent cannot message itself"
            elif receiver not in self._bus.topology.agents:
                why = "no such agent in the chain"
            else:
                why = f"not a chain neighbour (neighbours: {list(self.neighbours)})"
            raise TopologyError(f"{self.agent} -> {receiver!r}: refused a {message.TYPE}: {why}")
        return _wire_copy(message)

    async def receive(
        self, interval: int, round: str | None = None, count: int | None = None, *, timeout: float | None = None
    ) -> tuple[Message, ...]:
        """Waits for the ``count`` messages of (interval, round) addressed to the owner.

        Messages of later rounds that arrive first are kept until asked for. Rounds must
        be received in order (interval by interval, in the order of the declared rounds,
        e.g. signal before amounts). ``round`` is ``None`` for message types without a
        round; ``count`` is one message per neighbour when omitted; ``timeout`` is the
        bus timeout when omitted (after a timeout the messages that arrived stay, for a
        receive of the same round to wait on).

        Returns:
            The messages sorted by sender chain index, then type name (``Stimulation``
            before ``Suppression``), whatever order they arrived in.

        Raises:
            DeliveryTimeout: not all arrived within the timeout.
            BusClosed: the bus was or gets closed, or an agent failed.
            MessageError: a round received already or skipped, or more than ``count``
                messages.
        """
        if count is None:
            count = len(self.neighbours)
        batch = await self._inbox.take(interval, round, count, self._bus.timeout if timeout is None else timeout)
        index = self._bus.topology.index
        return tuple(sorted(batch, key=lambda m: (index(m.sender), m.TYPE)))

    def __repr__(self) -> str:
        return f"Mailbox({self.agent!r})"


def _wire_copy(message: Message) -> tuple[Message, bytes]:
    """Returns ``message`` as the receiving end of a socket would decode it, and its bytes.

    The caller checked that its type is declared, so its own format decodes the bytes.

    Raises:
        MessageError: the message would not survive the wire (e.g. a NaN, a float interval).
    """
    wire = message_format(type(message))
    try:
        payload = wire.encode(message)
        copy = wire.decode(payload)
    except (ValueError, TypeError) as exc:  # MessageError is a ValueError
        raise MessageError(
            f"{message.sender} -> {message.receiver!r}: refused a {message.TYPE} that does not "
            f"survive a round trip through bytes: {exc}"
        ) from None
    if len(payload) > wire.max_bytes:
        raise MessageError(
            f"{message.sender} -> {message.receiver!r}: refused a {message.TYPE} of {len(payload)} bytes, more than "
            f"{message.TYPE}.MAX_BYTES = {wire.max_bytes}; send what the neighbour needs, or declare the bound "
            "the type needs"
        )
    return copy, payload


class MessageBus:
    """Carries the declared messages of a controller between chain neighbours.

    Args:
        agents: agent ids in chain order.
        messages: the only message types that may cross (SelfEx's by default).
        record: keep every delivered message for :meth:`traffic`.
        timeout: seconds a :meth:`Mailbox.receive` waits before :class:`DeliveryTimeout`.
        transport: how messages reach inboxes; an :class:`InProcessTransport` over
            ``agents`` when omitted.

    Raises:
        TopologyError: bad agent ids (see :class:`ChainTopology`).
        ValueError: ``timeout`` is not a positive finite number.
    """

    def __init__(
        self,
        agents: Sequence[str],
        *,
        messages: MessageSet = SELFEX_MESSAGES,
        record: bool = False,
        timeout: float = 10.0,
        transport: Transport | None = None,
    ) -> None:
        if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"timeout must be a positive number of seconds, got {timeout!r}")
        self.topology = ChainTopology(agents)
        self.timeout = float(timeout)
        self.messages = messages
        """The message types that may cross."""
        self.transport: Transport = (
            InProcessTransport(self.topology.agents, messages) if transport is None else transport
        )
        self._refused: list[str] = []
        self._record = record
        self._traffic: list[Message] = []
        self._counts: Counter[str] = Counter()
        self._handed_out: set[str] = set()
        self._closed: str | None = None

    def mailbox(self, agent: str) -> Mailbox:
        """Returns the mailbox of ``agent``; each agent gets exactly one.

        Raises:
            TopologyError: ``agent`` is not in the chain.
            RuntimeError: the mailbox of ``agent`` was handed out already.
        """
        self.topology.index(agent)
        if agent in self._handed_out:
            raise RuntimeError(f"the mailbox of {agent} was handed out already")
        self._handed_out.add(agent)
        return Mailbox(self, agent)

    async def _deliver(self, message: Message, payload: bytes) -> None:
        """Delivers a message validated by :meth:`Mailbox.send`, then counts and records it."""
        if self._closed is not None:
            raise BusClosed(self._closed)
        await self.transport.deliver(message, payload)
        counts = self._counts
        counts["messages"] += 1
        counts[message.TYPE] += 1
        if self.messages.rounds:
            counts[message.round] += 1
        if self._record:
            self._traffic.append(message)

    def close(self) -> None:
        """Closes the bus: pending and later receives and sends raise :class:`BusClosed`."""
        self._shut(_closed_reason(None, None))

    def fail(self, agent: str, exc: BaseException) -> None:
        """Closes the bus because ``agent`` crashed with ``exc``, so no neighbour waits forever.

        Every pending and later receive and send raises :class:`BusClosed` naming
        ``agent`` and ``exc``. Only the text of ``exc`` is kept.
        """
        self._shut(_closed_reason(agent, exc))

    def _shut(self, reason: str) -> None:
        if self._closed is None:
            self._closed = reason
            self.transport.close(reason)

    @property
    def recording(self) -> bool:
        """Whether delivered messages are kept for :meth:`traffic`."""
        return self._record

    def traffic(self) -> tuple[Message, ...]:
        """Returns every delivered message, in an order independent of scheduling.

        Sorted by interval, round (signal before amounts), sender chain index, receiver
        chain index, then type; at most one message has each such key (:meth:`Inbox.put`).

        Raises:
            RuntimeError: the bus was built with ``record=False``.
        """
        if not self._record:
            raise RuntimeError("traffic() needs MessageBus(..., record=True)")
        return traffic_order(self._traffic, self.topology, self.messages)

    def refused(self) -> tuple[str, ...]:
        """Why each send the bus refused was refused, in order (even when the agent caught the error)."""
        return tuple(self._refused)

    def counts(self) -> dict[str, int]:
        """Returns how many messages were delivered: in all, per type and per round."""
        keys = ("messages", *(t.TYPE for t in self.messages.types), *self.messages.rounds)
        return {key: self._counts[key] for key in keys}


def traffic_order(
    messages: Sequence[Message], topology: ChainTopology, message_set: MessageSet = SELFEX_MESSAGES,
) -> tuple[Message, ...]:
    """``messages`` in an order independent of scheduling (the order of :meth:`MessageBus.traffic`).

    Sorted by interval, round (in ``message_set``'s order, e.g. signal before amounts),
    sender chain index, receiver chain index, then type.
    """
    index = topology.index
    return tuple(sorted(messages, key=lambda m: (
        *_message_key(message_set, m), index(m.sender), index(m.receiver), m.TYPE)))
