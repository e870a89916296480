"""Controllers that break the rules of selfex_marl.testing, one rule each (and one that keeps them).

Importable by name (``breakers:make_...``) once this folder is on ``sys.path``, so the
agent processes of a tcp run can build them too.
"""

from __future__ import annotations

import itertools
import random
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from selfex_marl.agents.controller import UnitAgent
from selfex_marl.messaging import MessageError, MessageSet, WireMessage


@dataclass(frozen=True, slots=True)
class Ping(WireMessage):
    CODE: ClassVar[int] = 1
    sender: str
    receiver: str
    interval: int
    value: float


@dataclass(frozen=True, slots=True)
class Gossip(WireMessage):
    """Never declared by anybody."""

    CODE: ClassVar[int] = 2
    sender: str
    receiver: str
    interval: int
    value: float


class PingAgent(UnitAgent):
    """Keeps the rules: sends its neighbours a number, pushes by what it got back."""

    MESSAGES = MessageSet((Ping,))

    def __init__(self, agent_id, neighbours) -> None:
        super().__init__(agent_id)
        self.neighbours = tuple(neighbours)
        self.level = 0.0

    def act(self, observation):
        return np.array([self.level, 0.0, 0.0], dtype=np.float32)

    def targets(self, interval):
        return self.neighbours

    def message(self, receiver, interval):
        return Ping(self.agent_id, receiver, interval, self.level + 1.0)

    async def end_interval(self, command):
        for receiver in self.targets(command.interval):
            await self.mailbox.send(self.message(receiver, command.interval))
        received = await self.mailbox.receive(command.interval)
        self.level = 0.5 * sum(m.value for m in received) / max(1, len(received))


def make_polite(agent_ids, topology, seed, config):
    return {a: PingAgent(a, topology.neighbours(a)) for a in agent_ids}


def make_holding_a_neighbour(agent_ids, topology, seed, config):
    agents = make_polite(agent_ids, topology, seed, config)
    for agent in agents.values():
        agent.peer = agents[agent.neighbours[0]]  # a direct line to a neighbour, past the bus
    return agents


class FarTalker(PingAgent):
    def targets(self, interval):
        return ("unit_2",) if self.agent_id == "unit_0" else self.neighbours  # unit_0 skips unit_1


def make_messaging_a_non_neighbour(agent_ids, topology, seed, config):
    return {a: FarTalker(a, topology.neighbours(a)) for a in agent_ids}


class QuietFarTalker(PingAgent):
    async def end_interval(self, command):
        try:
            await self.mailbox.send(self.message("unit_2", command.interval))  # unit_0's only: refused...
        except MessageError:
            pass  # ...and the refusal swallowed
        return await PingAgent.end_interval(self, command)


def make_hiding_a_refused_send(agent_ids, topology, seed, config):
    return {a: (QuietFarTalker if a == "unit_0" else PingAgent)(a, topology.neighbours(a)) for a in agent_ids}


class Gossiper(PingAgent):
    def message(self, receiver, interval):
        return Gossip(self.agent_id, receiver, interval, 1.0)


def make_sending_an_undeclared_type(agent_ids, topology, seed, config):
    return {a: Gossiper(a, topology.neighbours(a)) for a in agent_ids}


def make_sharing_a_list(agent_ids, topology, seed, config):
    shared = []
    agents = make_polite(agent_ids, topology, seed, config)
    for agent in agents.values():
        agent.log = shared  # every agent appends to (and could read) the same list
    return agents


class Gambler(PingAgent):
    def act(self, observation):
        return np.array([random.random(), 0.0, 0.0], dtype=np.float32)  # the global generator, unseeded


def make_unseeded(agent_ids, topology, seed, config):
    return {a: Gambler(a, topology.neighbours(a)) for a in agent_ids}


_CALLS = itertools.count()


class Counter(PingAgent):
    def act(self, observation):  # a module-level counter: shared by all agents of one process
        return np.array([float(next(_CALLS) % 3), 0.0, 0.0], dtype=np.float32)


def make_module_counter(agent_ids, topology, seed, config):
    global _CALLS
    _CALLS = itertools.count()
    return {a: Counter(a, topology.neighbours(a)) for a in agent_ids}
