"""Where the agents of an episode live: the agent-pool protocol, and the in-process pool.

The runner (:class:`~selfex_marl.runtime.runner.EpisodeRunner`) reaches the agents only
through an :class:`AgentPool`: it starts them and gets one :class:`AgentLink` per unit,
tells the pool when an interval starts and when an agent reported a failure, and at the
end stops the live agents and collects what their side logged. Two pools exist:

* :class:`InProcessPool`: one asyncio task per agent, talking over a
  :class:`~selfex_marl.messaging.bus.MessageBus` (or not at all, for patterns);
* :class:`~selfex_marl.distributed.process_pool.ProcessPool`: one OS process per
  lymphnode over TCP, where an agent can be lost (an injected kill, a dropped link).

A pool holds the agents; the runner holds the environment. Neither an agent nor its link
holds a reference to the environment, to another agent, or to the pool.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from selfex_marl.agents.controller import ControllerFactory, UnitAgent, build_agents
from selfex_marl.agents.link import Command, Failure, QueueLink, Reply, Stop
from selfex_marl.messaging.bus import ChainTopology, MessageBus
from selfex_marl.messaging.messages import Message


@dataclass(frozen=True, slots=True)
class AgentLost:
    """An agent that is gone for the rest of the episode: the runner treats it as passive.

    A link puts one in its replies when its connection ends (``kind`` ``"lost"``); a pool
    returns them from :meth:`AgentPool.begin_interval` for agents it ended (``"kill"``).
    """

    agent: str
    reason: str
    kind: str = "lost"


class CommandSink(Protocol):
    def put_nowait(self, command: Command, /) -> None: ...


class ReplySource(Protocol):
    async def get(self) -> Reply | AgentLost: ...


class AgentLink(Protocol):
    """The runner's end of one agent's link: commands go down, replies come up, in order.

    Every ``Observe`` gets an ``Action`` (or a ``Failure``), every ``EndInterval`` an
    ``IntervalReport`` (or a ``Failure``); a link whose agent is gone yields an
    :class:`AgentLost`.
    """

    commands: CommandSink
    replies: ReplySource


class AgentPool(Protocol):
    """The agents of one episode, wherever they run; the runner's only way to them."""

    async def start(self, agents: Sequence[str], seed: int) -> Mapping[str, AgentLink]:
        """Starts one agent per id (chain order); returns each one's link.

        Raises:
            Exception: the agents could not be started (none is left running).
        """

    async def begin_interval(self, interval: int) -> Sequence[AgentLost]:
        """Called before the first command of every interval; returns agents ended now (faults)."""

    def fail(self, failure: Failure) -> None:
        """An agent reported ``failure``: let the others stop waiting for it."""

    def take_events(self) -> list[dict[str, Any]]:
        """Fault events the agents' side reported since the last call (links they gave up)."""

    async def stop(self, live: Sequence[str]) -> None:
        """Tells the ``live`` agents the episode is over; waits, bounded, until all are gone."""

    def traffic(self) -> tuple[Message, ...]:
        """Every message the agents exchanged, in :meth:`MessageBus.traffic`'s order (or ``()``)."""

    def close(self) -> None:
        """The last resort, after the event loop ended (also on an error): nothing is left running."""


class CallTimeout(Exception):
    """An in-process agent's code (or its factory) held the process past the reply timeout."""


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def _alarm(handler: object) -> Iterator[None]:
    """Installs ``handler`` for SIGALRM for the block; the timer is off and the old handler back after."""
    previous = signal.signal(signal.SIGALRM, handler)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@contextlib.contextmanager
def bounded(seconds: float) -> Iterator[None]:
    """Raises :class:`CallTimeout` in the block's code after ``seconds`` (main thread only; elsewhere unbounded)."""
    if not _main_thread():
        yield
        return

    def expire(signum: int, frame: object) -> None:
        raise CallTimeout(f"did not return within {seconds} s")

    with _alarm(expire):
        signal.setitimer(signal.ITIMER_REAL, seconds)
        yield


class _Watchdog:
    """Stops an agent whose code holds the event loop past ``timeout`` seconds (an ``act`` that blocks).

    An asyncio deadline cannot fire while one task's synchronous code runs, so while some
    agent handles a command a SIGALRM timer checks that the loop still turns (a tick every
    tenth of the timeout); if it has not turned for ``timeout`` seconds, the code running,
    the blocking agent's, raises :class:`CallTimeout`, which the agent reports as its
    failure. Only in the main thread; elsewhere nothing is watched.
    """

    def __init__(self, timeout: float) -> None:
        self.timeout = timeout
        self._busy = 0
        self._tick = time.monotonic()
        self._stack: contextlib.ExitStack | None = None
        self._ticker: asyncio.TimerHandle | None = None

    def start(self) -> None:
        if not _main_thread():
            return
        self._stack = contextlib.ExitStack()
        self._stack.enter_context(_alarm(self._expire))
        self._beat()

    def _beat(self) -> None:
        self._tick = time.monotonic()
        self._ticker = asyncio.get_running_loop().call_later(self.timeout / 10, self._beat)

    def _expire(self, signum: int, frame: object) -> None:
        held = time.monotonic() - self._tick
        if held >= self.timeout:
            signal.setitimer(signal.ITIMER_REAL, self.timeout)  # again, should the agent swallow the error
            raise CallTimeout(f"held the event loop for over {self.timeout} s (a blocking call in act, "
                              "end_interval or the factory?)")
        signal.setitimer(signal.ITIMER_REAL, self.timeout - held)

    def enter(self) -> None:
        self._busy += 1
        if self._busy == 1 and self._stack is not None:
            signal.setitimer(signal.ITIMER_REAL, self.timeout)

    def leave(self) -> None:
        self._busy -= 1
        if self._busy == 0 and self._stack is not None:
            signal.setitimer(signal.ITIMER_REAL, 0)

    def stop(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
            self._ticker = None
        if self._stack is not None:
            self._stack.close()
            self._stack = None


class _WatchedLink(QueueLink):
    """A :class:`QueueLink` whose agent is watched from a command's receipt to its reply."""

    def __init__(self, watchdog: _Watchdog) -> None:
        super().__init__()
        self._watchdog = watchdog
        self._inside = False

    async def receive(self) -> Command:
        command = await super().receive()
        if not isinstance(command, Stop):
            self._inside = True
            self._watchdog.enter()
        return command

    async def reply(self, reply: Reply) -> None:
        if self._inside:
            self._inside = False
            self._watchdog.leave()
        await super().reply(reply)


class InProcessPool:
    """One asyncio task per agent, each serving a :class:`~selfex_marl.agents.link.QueueLink`.

    Args:
        agents: agent id -> agent (its mailbox, if it talks, is already on ``bus``).
        bus: the bus the agents' mailboxes belong to, or None if none talk.
        timeout: an agent whose code holds the event loop this long (seconds) fails
            with :class:`CallTimeout`; None: not watched.
    """

    def __init__(self, agents: Mapping[str, UnitAgent], bus: MessageBus | None = None,
                 timeout: float | None = None) -> None:
        self.agents, self.bus = dict(agents), bus
        self._tasks: list[asyncio.Task] = []
        self._links: dict[str, QueueLink] = {}
        self._watchdog = None if timeout is None else _Watchdog(timeout)

    @classmethod
    def from_factory(
        cls, factory: ControllerFactory, agents: Sequence[str], seed: int, options: Mapping[str, Any], *,
        record: bool = False, timeout: float = 10.0, name: str = "the controller",
    ) -> InProcessPool:
        """Builds every agent with ``factory`` and, if they talk, the bus of their declared
        message types, connecting each agent to its own mailbox.

        Args:
            factory: ``make_agents(agent_ids, topology, seed, options)``
                (:mod:`selfex_marl.agents.controller`).
            agents: the agent ids, in chain order.
            seed: the run's seed.
            options: the controller's options.
            record: keep every message for :meth:`traffic`.
            timeout: the bus timeout (seconds a receive waits), and the longest the
                factory, or an agent's code, may hold the process.
            name: the controller's name, for error messages.

        Raises:
            ValueError: the factory raised, did not return within ``timeout``, or built
                something else than one agent per id (see
                :func:`~selfex_marl.agents.controller.build_agents`).
        """
        topology = ChainTopology(agents)
        with bounded(timeout):  # a factory that blocks fails like one that raises
            made, messages = build_agents(factory, topology.agents, topology, seed, options, name=name)
        bus = None
        if messages.types:
            bus = MessageBus(topology.agents, messages=messages, record=record, timeout=timeout)
            for agent_id, agent in made.items():
                agent.connect(bus.mailbox(agent_id))
        return cls(made, bus, timeout)

    async def start(self, agents: Sequence[str], seed: int) -> Mapping[str, AgentLink]:
        if set(agents) != set(self.agents):
            raise ValueError(f"agents {sorted(self.agents)} do not match the env's {list(agents)}")
        if self._watchdog is None:
            self._links = {a: QueueLink() for a in agents}
        else:
            self._watchdog.start()
            self._links = {a: _WatchedLink(self._watchdog) for a in agents}
        self._tasks = [asyncio.create_task(self.agents[a].serve(self._links[a]), name=a) for a in agents]
        return self._links

    async def begin_interval(self, interval: int) -> Sequence[AgentLost]:
        return ()

    def fail(self, failure: Failure) -> None:
        if self.bus is not None:
            self.bus.fail(failure.agent, RuntimeError(failure.error))

    def take_events(self) -> list[dict[str, Any]]:
        return []

    async def stop(self, live: Sequence[str]) -> None:
        for agent in live:
            self._links[agent].commands.put_nowait(Stop())
        done, pending = await asyncio.wait(self._tasks, timeout=1.0) if self._tasks else ((), ())
        for task in pending:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)  # failures were already reported
        if self._watchdog is not None:
            self._watchdog.stop()

    def traffic(self) -> tuple[Message, ...]:
        return self.bus.traffic() if self.bus is not None and self.bus.recording else ()

    def close(self) -> None:
        """The tasks ended with the event loop; the watchdog's timer is stopped (also after an error)."""
        if self._watchdog is not None:
            self._watchdog.stop()
