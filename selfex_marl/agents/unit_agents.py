"""Agents: one object per unit, each given only its own observation, the clock and its mailbox.

An agent holds no reference to another agent, to the environment or to any shared
structure: its only ways out are its :class:`~selfex_marl.agents.link.QueueLink` to the
environment and, for SelfEx, its :class:`~selfex_marl.messaging.bus.Mailbox`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import NDArray

from selfex_marl.agents.link import (
    Action,
    EndInterval,
    Failure,
    IntervalReport,
    Observe,
    QueueLink,
    Stop,
)
from selfex_marl.agents.lymphnode import Lymphnode
from selfex_marl.messaging.bus import Mailbox
from selfex_marl.messaging.messages import Message, Round
from selfex_marl.observation import CLOCK_INDEX, ORIENTATION, phase_of
from selfex_marl.patterns import PatternController


class UnitAgent(ABC):
    """A controller of one unit, driven through its link by the environment."""

    def __init__(self, agent_id: str) -> None:
        self.agent_id = agent_id

    @abstractmethod
    def act(self, observation: NDArray[np.float64]) -> NDArray[np.float32]:
        """Returns the force (paper axes, unit frame) for the phase the clock shows."""

    @abstractmethod
    async def end_interval(self, command: EndInterval) -> IntervalReport:
        """Adapts at the end of an interval (exchanging messages if the agent talks)."""

    async def serve(self, link: QueueLink) -> None:
        """Answers the environment's commands until ``Stop``; a raised error is reported, not lost."""
        try:
            while True:
                command = await link.receive()
                if isinstance(command, Stop):
                    return
                if isinstance(command, Observe):
                    await link.reply(Action(self.act(command.observation)))
                else:
                    await link.reply(await self.end_interval(command))
        except Exception as exc:  # noqa: BLE001 - any failure becomes a report naming this agent
            await link.reply(Failure(self.agent_id, f"{type(exc).__name__}: {exc}"))
            raise


class PatternAgent(UnitAgent):
    """Plays one unit's part of a pre-coded pattern from the clock alone; sends no messages."""

    def __init__(self, agent_id: str, controller: PatternController) -> None:
        super().__init__(agent_id)
        self._controller = controller

    def act(self, observation: NDArray[np.float64]) -> NDArray[np.float32]:
        return self._controller.act(observation[CLOCK_INDEX])

    async def end_interval(self, command: EndInterval) -> IntervalReport:
        return IntervalReport()


class SelfExAgent(UnitAgent):
    """A unit with its own lymphnode, talking only to its chain neighbours (Algorithm 1)."""

    def __init__(self, agent_id: str, lymphnode: Lymphnode, mailbox: Mailbox) -> None:
        super().__init__(agent_id)
        self._node = lymphnode
        self._mailbox = mailbox
        self._started = False

    def act(self, observation: NDArray[np.float64]) -> NDArray[np.float32]:
        if not self._started:  # Sensing: current orientation -> select antibody (eq. 1)
            self._node.select_initial(observation[ORIENTATION])
            self._started = True
        return self._node.action(phase_of(observation)).astype(np.float32)  # TEST

    async def end_interval(self, command: EndInterval) -> IntervalReport:
        node, mailbox = self._node, self._mailbox
        node.evaluate(command.delta_s)  # EVALUATE
        for message in node.signals(command.interval):
            await mailbox.send(message)
        node.receive_signals(await self._receive(command.interval, "signal", 1))
        for message in node.amounts(command.interval):
            await mailbox.send(message)
        node.receive_amounts(await self._receive(command.interval, "amounts", 2))
        return node.adapt(command.observation[ORIENTATION])  # concentrations, α, β, select

    async def _receive(self, interval: int, round: Round, per_neighbour: int) -> tuple[Message, ...]:
        """Waits for ``per_neighbour`` messages of (interval, round) from each of the node's neighbours.

        The seam where an agent over a lossy transport handles a neighbour that is gone
        (:mod:`selfex_marl.distributed.agent_process`).
        """
        return await self._mailbox.receive(interval, round, per_neighbour * len(self._node.neighbours))
