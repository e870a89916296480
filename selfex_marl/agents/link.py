"""The link between the environment and one agent: commands down, replies up.

This is not an inter-agent channel: it carries only what the environment gives every
agent of its own (its observation, which includes the shared clock, and its own ΔS and
energy at the end of an interval) and the agent's action back. An agent's replies to
``EndInterval`` include an :class:`IntervalReport`, the experimenter's probe into the
agent's private state for logging; no other agent ever sees it.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, slots=True)
class Observe:
    """Act on this observation (the clock inside says which phase)."""

    observation: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class EndInterval:
    """The interval is over: here are the agent's own ΔS and energy; exchange and adapt."""

    interval: int
    delta_s: float
    energy: float
    observation: NDArray[np.float64]
    """The observation at the end of the interval (the orientation q' of Algorithm 1)."""


@dataclass(frozen=True, slots=True)
class Stop:
    """The episode is over."""


Command = Observe | EndInterval | Stop


@dataclass(frozen=True, slots=True)
class IntervalReport:
    """An agent's account of one interval end, for logging (never sent to other agents)."""

    selected: int | None = None
    """Antibody selected for the next interval."""
    feedback: int = 0
    """Feedback sign of the antibody tested in the interval (+1/-1; 0 for non-immune agents)."""
    concentrations: tuple[float, ...] = ()
    """Concentration of every antibody after the update."""
    alpha: bool = False
    beta: bool = False
    new_ids: tuple[int, ...] = ()
    alpha_parents: tuple[int, ...] = ()
    beta_parent: int | None = None
    new_actions: tuple = ()


@dataclass(frozen=True, slots=True)
class Action:
    """The agent's force for the phase it was asked about."""

    force: NDArray[np.float32]


@dataclass(frozen=True, slots=True)
class Failure:
    """The agent raised; the runner stops the episode and reports this."""

    agent: str
    error: str


Reply = Action | IntervalReport | Failure


class QueueLink:
    """The in-process link: two asyncio queues."""

    def __init__(self) -> None:
        self.commands: asyncio.Queue[Command] = asyncio.Queue()
        self.replies: asyncio.Queue[Reply] = asyncio.Queue()

    async def receive(self) -> Command:
        """Agent side: the next command."""
        return await self.commands.get()

    async def reply(self, reply: Reply) -> None:
        """Agent side: answers the last command."""
        await self.replies.put(reply)
