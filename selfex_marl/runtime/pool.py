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
from collections.abc import Mapping, Sequence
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


class InProcessPool:
    """One asyncio task per agent, each serving a :class:`~selfex_marl.agents.link.QueueLink`.

    Args:
        agents: agent id -> agent (its mailbox, if it talks, is already on ``bus``).
        bus: the bus the agents' mailboxes belong to, or None if none talk.
    """

    def __init__(self, agents: Mapping[str, UnitAgent], bus: MessageBus | None = None) -> None:
        self.agents, self.bus = dict(agents), bus
        self._tasks: list[asyncio.Task] = []
        self._links: dict[str, QueueLink] = {}

    @classmethod
    def from_factory(
        cls, factory: ControllerFactory, agents: Sequence[str], seed: int, config: Mapping[str, Any], *,
        record: bool = False, timeout: float = 10.0, name: str = "the controller",
    ) -> InProcessPool:
        """Builds every agent with ``factory`` and, if they talk, the bus of their declared
        message types, connecting each agent to its own mailbox.

        Args:
            factory: ``make_agents(agent_ids, topology, seed, config)``
                (:mod:`selfex_marl.agents.controller`).
            agents: the agent ids, in chain order.
            seed: the run's seed.
            config: the controller's options.
            record: keep every message for :meth:`traffic`.
            timeout: the bus timeout (seconds a receive waits).
            name: the controller's name, for error messages.

        Raises:
            ValueError: the factory built something else than one agent per id (see
                :func:`~selfex_marl.agents.controller.build_agents`).
        """
        topology = ChainTopology(agents)
        made, messages = build_agents(factory, topology.agents, topology, seed, config, name=name)
        bus = None
        if messages.types:
            bus = MessageBus(topology.agents, messages=messages, record=record, timeout=timeout)
            for agent_id, agent in made.items():
                agent.connect(bus.mailbox(agent_id))
        return cls(made, bus)

    async def start(self, agents: Sequence[str], seed: int) -> Mapping[str, AgentLink]:
        if set(agents) != set(self.agents):
            raise ValueError(f"agents {sorted(self.agents)} do not match the env's {list(agents)}")
        self._links = {a: QueueLink() for a in agents}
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

    def traffic(self) -> tuple[Message, ...]:
        return self.bus.traffic() if self.bus is not None and self.bus.recording else ()

    def close(self) -> None:
        """Nothing to do: the tasks ended with the event loop."""
