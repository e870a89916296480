"""One agent in its own OS process: ``python -m selfex_marl.distributed.agent_process``.

The environment spawns it (``main``: the secret on its standard input, 127.0.0.1,
plaintext), or ``selfex unit`` runs it on another host (:func:`run_agent` with a secret
file and TLS); both then run :func:`run_agent`:

1. connects to the environment, checks its ``Challenge``, listens for its neighbours and
   sends its ``Hello`` with the proof (:mod:`~selfex_marl.distributed.auth`);
2. gets ``Setup`` (the chain, its neighbours' addresses, the seed and the controller's
   options), builds its own unit with the controller's factory (resolved by name:
   a built-in, an entry point, ``module:factory``) exactly as the in-process pool calls
   it (SelfEx: its lymphnode from the pre-experiment file named in the options, its
   seed stream ``SeedSequence(seed).spawn(n)[unit]``), links to its neighbours
   (:class:`~selfex_marl.distributed.tcp_transport.TcpTransport`), answers ``Ready``;
3. serves the environment's commands with :meth:`~selfex_marl.agents.unit_agents.UnitAgent.serve`
   until ``Stop``, the end of the environment's stream, or ``idle_timeout`` without a command.

Every agent that talks gets a :class:`LossTolerantMailbox`, so any controller carries on
when a neighbour is lost: the lost neighbour is dropped, the receives wait for the others,
and the agent hears of it through :meth:`UnitAgent.neighbour_lost` (SelfEx drops it
from its lymphnode).

It imports no physics. Exit status: 0 after ``Stop``, 1 on a failure (reported to the
environment first when possible, a unit that cannot be built included) or a lost
environment, 2 on bad arguments or no secret on standard input.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from selfex_marl.agents.controller import build_agents
from selfex_marl.agents.link import (
    Command,
    EndInterval,
    Failure,
    IntervalReport,
    Reply,
    Stop,
)
from selfex_marl.runtime.registry import resolve_controller
from selfex_marl.distributed.auth import hello_proof, read_secret
from selfex_marl.distributed.connection import (
    FrameConnection,
    FutureQueue,
    RefusalLog,
    stderr_line,
)
from selfex_marl.distributed.handshake import CertificateRefused, await_challenge, dial
from selfex_marl.distributed.tcp_transport import HOST, PeerTimeout, TcpTransport
from selfex_marl.distributed.tls import Tls, tls_config
from selfex_marl.distributed.wire import (
    Hello,
    format_address,
    Ready,
    ReportEnvelope,
    Setup,
    WireError,
    decode_to_agent,
    encode,
)
from selfex_marl.messaging.bus import (
    ChainTopology,
    DeliveryTimeout,
    Mailbox,
    MessageBus,
)
from selfex_marl.messaging.framing import DEFAULT_MAX_SIZE
from selfex_marl.messaging.messages import Message, Round
from selfex_marl.processes import die_with_parent


class _Ended:
    """Put in the link's queue when the connection to the environment ends."""

    def __init__(self, reason: str) -> None:
        self.reason = reason


class AgentLink:
    """The agent's end of its link to the environment, over one TCP connection.

    Has the agent-side interface of :class:`~selfex_marl.agents.link.QueueLink`
    (``receive`` / ``reply``), so :meth:`UnitAgent.serve` runs on it unchanged. The wait
    for a command is bounded by the connection's idle timeout: a silent environment ends
    the link, and the episode with it.

    Args:
        agent: this agent's id.
        connection: the connection to the environment.
        annotate: returns what an interval's reply carries besides the report: the
            messages sent and the neighbour links given up during the interval.
        before_end_interval: called when an ``EndInterval`` arrives, before the agent
            sees it (the mailbox drops the neighbours lost since the last interval).
    """

    def __init__(
        self, agent: str, connection: FrameConnection, *,
        annotate: Callable[[], tuple[tuple[Message, ...], dict[str, str]]] = lambda: ((), {}),
        before_end_interval: Callable[[], None] = lambda: None,
    ) -> None:
        self.agent = agent
        self.annotate = annotate
        self.before_end_interval = before_end_interval
        self._refuse = RefusalLog()
        self.errors = self._refuse.lines
        self._connection = connection
        self._frames = FutureQueue()
        self._interval = -1
        self.lost: str | None = None
        """Why the link to the environment ended without a ``Stop`` (None while it has not)."""
        connection.set_handlers(self._frames.put_nowait, lambda reason: self._frames.put_nowait(_Ended(reason)))

    async def read(self) -> Setup | Command:
        """The next well-formed frame from the environment; ``Stop`` when it is gone.

        A malformed frame, or one of an unknown kind, is refused (logged) and skipped.
        """
        while True:
            payload = await self._frames.get()
            if isinstance(payload, _Ended):
                self.lost = payload.reason
                if payload.reason != "the connection closed":  # a normal end says nothing
                    self._refuse(f"{self.agent}: gave up the environment link: {payload.reason}")
                self._frames.put_nowait(payload)  # every later read ends too
                return Stop()
            try:
                return decode_to_agent(payload)
            except WireError as exc:
                self._refuse(f"{self.agent}: refused a frame from the environment: {exc}")

    async def receive(self) -> Command:
        """Agent side: the next command."""
        command = await self.read()
        while isinstance(command, Setup):
            self._refuse(f"{self.agent}: refused a second Setup")
            command = await self.read()
        if isinstance(command, EndInterval):
            self._interval = command.interval
            self.before_end_interval()
        return command

    async def reply(self, reply: Reply | Hello | Ready) -> None:
        """Agent side: answers the last command (an interval's report with its annotations)."""
        if isinstance(reply, IntervalReport):
            sent, dropped = self.annotate()
            reply = ReportEnvelope(self._interval, reply, sent, dropped)
        if not self._connection.write(encode(reply)):
            raise ConnectionError(f"{self.agent}: the environment link is closed")

    def close(self) -> None:
        """Closes the link to the environment."""
        self._connection.close()


class LossTolerantMailbox:
    """An agent's mailbox over tcp, whose neighbours may go away (their process died or went silent).

    It has the :class:`~selfex_marl.messaging.bus.Mailbox` interface the agent uses. A
    lost neighbour is dropped: its pending messages leave the inbox, ``neighbours`` no
    longer lists it, a message to it is dropped by the transport, and the agent's
    ``neighbour_lost`` hook is called once. A receive waits until every remaining
    neighbour's messages are in, a link is lost (then it drops that neighbour and waits
    for the rest), or the link of a neighbour whose messages are missing has carried
    nothing for ``silence_timeout`` since the receive began (then it drops that neighbour,
    closing its link). While it waits it sends a ``KeepAlive`` on every live link every
    ``silence_timeout / KEEP_ALIVES_PER_TIMEOUT``: a neighbour waiting for this agent's
    next round, while this agent waits for a silent one, does not give up on it too.

    Args:
        mailbox: the agent's mailbox on the bus over ``transport``.
        transport: the agent's tcp transport.
        silence_timeout: how long the link of a neighbour awaited may stay silent before it is dropped.
        on_lost: called with each neighbour dropped (the agent's hook).
    """

    KEEP_ALIVES_PER_TIMEOUT = 4

    def __init__(self, mailbox: Mailbox, transport: TcpTransport, silence_timeout: float,
                 on_lost: Callable[[str], None]) -> None:
        self.agent = mailbox.agent
        self.silence_timeout = silence_timeout
        self._mailbox, self._transport, self._on_lost = mailbox, transport, on_lost
        self._live = list(mailbox.neighbours)
        self._dropped: dict[str, str] = {}
        self._beat: asyncio.TimerHandle | None = None

    @property
    def neighbours(self) -> tuple[str, ...]:
        """The neighbours still linked, in chain order."""
        return tuple(self._live)

    def take_dropped(self) -> dict[str, str]:
        """Returns and forgets the neighbours dropped since the last call, with why."""
        dropped, self._dropped = self._dropped, {}
        return dropped

    def drop_lost(self) -> None:
        """Drops every neighbour whose link the transport has lost since the last call."""
        for neighbour, reason in self._transport.lost.items():
            if neighbour in self._live:
                self._live.remove(neighbour)
                self._transport.inbox(self.agent).discard(neighbour)
                self._dropped[neighbour] = reason
                self._on_lost(neighbour)

    async def send(self, message: Message) -> None:
        await self._mailbox.send(message)  # to a lost neighbour: dropped by the transport

    def _keep_alive(self) -> None:
        """Sends a ``KeepAlive`` on every live link, and again a period later (until the receive ends)."""
        self._transport.keep_alive()
        period = self.silence_timeout / self.KEEP_ALIVES_PER_TIMEOUT
        self._beat = asyncio.get_running_loop().call_later(period, self._keep_alive)

    async def receive(self, interval: int, round: Round | None = None, count: int | None = None) -> tuple[Message, ...]:
        """Waits for the (interval, round) messages of the neighbours still linked.

        ``count`` is messages per neighbour times ``len(neighbours)`` (one per neighbour
        when omitted), as for :meth:`Mailbox.receive`; a drop lowers it by the dropped
        neighbour's share.
        """
        live = len(self._live)  # the count was made for these neighbours
        if count is None:
            per_neighbour = 1
        elif live and count % live == 0:
            per_neighbour = count // live
        elif count == 0:
            per_neighbour = 0
        else:
            raise ValueError(f"{self.agent}: count {count} is not a whole number per neighbour ({live} neighbours)")
        loop, task = asyncio.get_running_loop(), asyncio.current_task()
        start = loop.time()
        check = start + self.silence_timeout  # no link can have been silent that long before
        state = {"waiting": False, "interrupted": False}

        def interrupt() -> None:  # a link was lost while we wait: stop, drop it, wait for the others
            if state["waiting"] and not state["interrupted"]:
                state["interrupted"] = True
                task.cancel()

        def silent_since(neighbour: str) -> float:
            return max(start, self._transport.heard(neighbour))

        unregister = self._transport.on_loss(interrupt)
        self._beat = loop.call_later(self.silence_timeout / self.KEEP_ALIVES_PER_TIMEOUT, self._keep_alive)
        try:
            while True:
                self.drop_lost()
                state["interrupted"], state["waiting"] = False, True
                try:
                    return await self._mailbox.receive(interval, round, per_neighbour * len(self._live),
                                                       timeout=max(0.0, check - loop.time()))
                except asyncio.CancelledError:
                    if not state["interrupted"] or task.uncancel() > 0:  # cancelled from outside: pass it on
                        raise
                except DeliveryTimeout as exc:
                    state["waiting"] = False
                    arrived = [sender for sender, _ in exc.arrived]
                    awaited = [nb for nb in self._live if arrived.count(nb) < per_neighbour]
                    now = loop.time()
                    for neighbour in awaited:
                        if now - silent_since(neighbour) >= self.silence_timeout:
                            self._transport.drop(neighbour, f"silent for {self.silence_timeout:g} s in interval "
                                                            f"{interval} round {round!r}")
                    heard = [silent_since(nb) for nb in awaited if nb not in self._transport.lost]
                    check = min(heard, default=now) + self.silence_timeout
                finally:
                    state["waiting"] = False
        finally:
            self._beat.cancel()
            unregister()


@dataclass(frozen=True)
class UnitSettings:
    """What one agent process needs before the environment's ``Setup``: who it is and where things are."""

    agent: str
    """This agent's id, e.g. ``unit_3``."""
    controller: str
    """The controller's name; the environment refuses another than its own."""
    env: tuple[str, int]
    """Where the environment listens."""
    listen: tuple[str, int] = (HOST, 0)
    """Where this agent's neighbour listener binds (port 0: any free port)."""
    advertise: tuple[str, int] | None = None
    """Where its neighbours reach that listener (None: the listener's address; an unspecified
    host, ``0.0.0.0``, becomes this host's address towards the environment)."""
    connect_timeout: float = 10.0
    """Seconds to reach the environment, and to link to the neighbours."""
    setup_timeout: float | None = None
    """Seconds to wait for the ``Setup``, which comes when every unit has joined (None: ``idle_timeout``)."""
    idle_timeout: float = 300.0
    """Seconds a link may carry no frame before it counts as lost."""
    max_frame: int = DEFAULT_MAX_SIZE
    """Largest accepted frame payload, bytes."""
    local_options: dict[str, Any] = field(default_factory=dict)
    """Options of this host that replace the environment's (e.g. where the repertoire file is here)."""


async def run_agent(settings: UnitSettings, secret: bytes, tls: Tls | None = None) -> int:
    """Connects, gets the run's ``Setup``, builds its unit, links to the neighbours, serves; returns the exit status.

    ``secret`` (the run's) makes the proofs of its ``Hello`` and ``PeerHello``s and checks
    its listeners' ``Challenge``s (:mod:`~selfex_marl.distributed.auth`); ``tls``, when
    given, wraps every connection.
    """
    agent, timeout = settings.agent, settings.connect_timeout
    transport = link = None  # transport: the neighbour links' (its listener first)

    def env_connection() -> FrameConnection:
        return FrameConnection(max_size=settings.max_frame, idle_timeout=settings.setup_timeout or settings.idle_timeout)

    try:
        env = await dial(*settings.env, env_connection, None if tls is None else tls.client, timeout)
        nonce, binding = await await_challenge(env, secret, timeout, "the environment")
        transport = TcpTransport(agent, secret, max_frame=settings.max_frame, handshake_timeout=timeout,
                                 idle_timeout=settings.idle_timeout, tls=tls)
        port = await transport.listen(*settings.listen)
        host, port = settings.advertise or (settings.listen[0], port)
        if host in ("0.0.0.0", "::"):  # bound to every address: name the one the environment sees
            host = env.transport.get_extra_info("sockname")[0]
        link = AgentLink(agent, env)
        pid = os.getpid()
        await link.reply(Hello(agent, pid, settings.controller, host, port,
                               hello_proof(secret, nonce, binding, agent, pid, host, port)))
        setup = await link.read()  # bounded by setup_timeout: the environment waits for every unit
        env.set_idle_timeout(settings.idle_timeout)
        if not isinstance(setup, Setup):
            stderr_line(f"{agent}: expected Setup from the environment, got {type(setup).__name__}")
            return 1
        try:
            topology = ChainTopology(setup.agents)
            if agent not in setup.agents:
                raise ValueError(f"Setup gives the chain {list(setup.agents)}, without {agent}")
            neighbours = topology.neighbours(agent)
            if set(setup.peers) != set(neighbours):
                raise ValueError(f"Setup gives addresses for {sorted(setup.peers)}, "
                                 f"the neighbours are {list(neighbours)}")
            factory = resolve_controller(settings.controller).factory
            agents, messages = build_agents(factory, [agent], topology, setup.seed,
                                            {**setup.options, **settings.local_options},
                                            name=f"controller {settings.controller!r}")
            transport.configure(messages, setup.record)
            index = topology.index(agent)
            higher = {nb: setup.peers[nb] for nb in neighbours if topology.index(nb) > index}
            lower = [nb for nb in neighbours if topology.index(nb) < index]
            await transport.connect(higher, lower, timeout)
        except (PeerTimeout, ValueError, OSError) as exc:
            await link.reply(Failure(agent, f"{type(exc).__name__}: {exc}"))
            return 1
        unit_agent = agents[agent]
        take_dropped = dict
        if messages.types:
            bus = MessageBus(setup.agents, messages=messages, timeout=setup.neighbour_timeout, transport=transport)
            mailbox = LossTolerantMailbox(bus.mailbox(agent), transport, setup.neighbour_timeout,
                                          unit_agent.neighbour_lost)
            unit_agent.connect(mailbox)
            link.before_end_interval, take_dropped = mailbox.drop_lost, mailbox.take_dropped
        link.annotate = lambda: (transport.take_sent(), take_dropped())
        await link.reply(Ready())
        try:
            await unit_agent.serve(link)
        except Exception:  # noqa: BLE001 - serve() has reported it to the environment
            return 1
        return 0 if link.lost is None else 1
    except TimeoutError:
        stderr_line(f"{agent}: the environment at {format_address(settings.env)} did not answer within {timeout:g} s")
        return 1
    except CertificateRefused as exc:
        stderr_line(f"{agent}: refused the environment: {exc}")
        return 1
    except (ConnectionError, OSError) as exc:  # HandshakeError is a ConnectionError
        stderr_line(f"{agent}: lost the environment at {format_address(settings.env)}: {type(exc).__name__}: {exc}")
        return 1
    finally:
        if transport is not None:
            transport.close("agent process ends")
        if link is not None:
            link.close()


def build_parser() -> argparse.ArgumentParser:
    """Returns the parser of the agent process's command line."""
    parser = argparse.ArgumentParser(prog="python -m selfex_marl.distributed.agent_process", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-port", type=int, required=True, help="port of the environment on 127.0.0.1")
    parser.add_argument("--agent", required=True, help="this agent's id, e.g. unit_3")
    parser.add_argument("--controller", default="selfex", help="the controller's name (as selfex run --controller)")
    parser.add_argument("--connect-timeout", type=float, default=10.0, help="s to connect and link at start")
    parser.add_argument("--idle-timeout", type=float, default=300.0, help="s without a frame before a link is lost")
    parser.add_argument("--max-frame", type=int, default=DEFAULT_MAX_SIZE, help="largest accepted frame, bytes")
    parser.add_argument("--parent-pid", type=int, default=0, help="exit at once if this is not our parent")
    parser.add_argument("--tls", action="store_true", help="every connection over TLS (a certificate made here)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the agent process the environment spawns."""
    args = build_parser().parse_args(argv)
    die_with_parent(args.parent_pid)
    try:
        secret = read_secret(sys.stdin.buffer)  # never on the command line nor in the environment
    except ValueError as exc:
        stderr_line(f"{args.agent}: {exc}")
        return 2
    settings = UnitSettings(args.agent, args.controller, (HOST, args.env_port), connect_timeout=args.connect_timeout,
                            idle_timeout=args.idle_timeout, max_frame=args.max_frame)
    try:
        return asyncio.run(run_agent(settings, secret, tls_config(HOST) if args.tls else None))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
