"""The built-in controllers on the public API (:mod:`selfex_marl.agents.controller`):
SelfEx (one lymphnode per unit) and the Table 1 patterns.

An agent holds no reference to another agent, to the environment or to any shared
structure: its only ways out are its :class:`~selfex_marl.agents.link.QueueLink` to the
environment and, for SelfEx, its :class:`~selfex_marl.messaging.bus.Mailbox`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from selfex_marl.agents import repertoire_store
from selfex_marl.agents.antibody import Repertoire
from selfex_marl.agents.config import SelfExConfig
from selfex_marl.agents.controller import UnitAgent, unit_rng
from selfex_marl.agents.link import EndInterval, IntervalReport
from selfex_marl.agents.lymphnode import Lymphnode
from selfex_marl.agents.seeding import expected_as
from selfex_marl.messaging.bus import ChainTopology
from selfex_marl.messaging.messages import SELFEX_MESSAGES, Message, Round
from selfex_marl.observation import CLOCK_INDEX, ORIENTATION, phase_of
from selfex_marl.patterns import PATTERN_NAMES, PatternController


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

    MESSAGES = SELFEX_MESSAGES

    def __init__(self, agent_id: str, lymphnode: Lymphnode) -> None:
        super().__init__(agent_id)
        self._node = lymphnode
        self._started = False

    @property
    def lymphnode(self) -> Lymphnode:
        """The unit's own immune network."""
        return self._node

    def act(self, observation: NDArray[np.float64]) -> NDArray[np.float32]:
        if not self._started:  # Sensing: current orientation -> select antibody (eq. 1)
            self._node.select_initial(observation[ORIENTATION])
            self._started = True
        return self._node.action(phase_of(observation)).astype(np.float32)  # TEST

    async def end_interval(self, command: EndInterval) -> IntervalReport:
        node, mailbox = self._node, self.mailbox
        node.evaluate(command.delta_s)  # EVALUATE
        for message in node.signals(command.interval):
            await mailbox.send(message)
        node.receive_signals(await self._receive(command.interval, "signal", 1))
        for message in node.amounts(command.interval):
            await mailbox.send(message)
        node.receive_amounts(await self._receive(command.interval, "amounts", 2))
        return node.adapt(command.observation[ORIENTATION])  # concentrations, α, β, select

    def neighbour_lost(self, neighbour: str) -> None:
        self._node.drop_neighbour(neighbour)  # its cross affinities go; what it contributed stays

    async def _receive(self, interval: int, round: Round, per_neighbour: int) -> tuple[Message, ...]:
        """Waits for ``per_neighbour`` messages of (interval, round) from each of the node's neighbours."""
        return await self.mailbox.receive(interval, round, per_neighbour * len(self._node.neighbours))


class PatternFactory:
    """The controller of one Table 1 pattern: ``PatternFactory("Type1")(agent_ids, topology, seed, options)``.

    Unit ``i`` of the chain plays column ``floor(i * 10 / n)`` of the table; the seed and
    ``options`` are unused (a pattern is fixed).

    Raises:
        KeyError: ``name`` is not a pattern of Table 1.
    """

    def __init__(self, name: str) -> None:
        if name not in PATTERN_NAMES:
            raise KeyError(f"unknown pattern {name!r}; known: {list(PATTERN_NAMES)}")
        self.name = name

    def __call__(
        self, agent_ids: Sequence[str], topology: ChainTopology, seed: int, options: Mapping[str, Any],
    ) -> dict[str, UnitAgent]:
        n = len(topology.agents)
        return {a: PatternAgent(a, PatternController.for_unit(self.name, topology.index(a), n)) for a in agent_ids}

    def __repr__(self) -> str:
        return f"PatternFactory({self.name!r})"


OPEN_LOOP = "open-loop"
"""The controller of given per-unit forces, played from the clock alone like a pattern."""


def make_open_loop_agents(
    agent_ids: Sequence[str], topology: ChainTopology, seed: int, options: Mapping[str, Any],
) -> dict[str, UnitAgent]:
    """The open-loop controller: unit ``i`` plays ``options["forces"][i]``, its (P, N) forces.

    Raises:
        ValueError: ``options["forces"]`` missing, not finite, or not of shape (n_units, 2, 3).
    """
    if "forces" not in options:
        raise ValueError(f"controller {OPEN_LOOP!r} plays fixed forces: give them as its option 'forces', one "
                         "[[Px, Py, Pz], [Nx, Ny, Nz]] pair per unit (paper axes, N), e.g. --controller-config "
                         "'{\"forces\": [[[0, 1, 0], [0, 0, 0]], ...]}' (selfex upper-bound writes such forces)")
    forces = np.asarray(options["forces"], dtype=np.float64)
    shape = (len(topology.agents), 2, 3)
    if forces.shape != shape or not np.all(np.isfinite(forces)):
        raise ValueError(f"forces must be finite with shape {shape}, got {forces.shape}")
    return {a: PatternAgent(a, PatternController(forces[topology.index(a)].copy())) for a in agent_ids}


def selfex_config_of(options: Mapping[str, Any]) -> SelfExConfig:
    """The :class:`SelfExConfig` in a SelfEx controller's options (``options["selfex"]``: the
    options itself, a dict of its fields, or absent for the defaults).

    Raises:
        ConfigError: an unknown field or an invalid value (a ``ValueError``).
    """
    value = options.get("selfex")
    if value is None or isinstance(value, SelfExConfig):
        return value or SelfExConfig()
    return SelfExConfig.from_dict(value)


def make_selfex_agents(
    agent_ids: Sequence[str], topology: ChainTopology, seed: int, options: Mapping[str, Any],
) -> dict[str, UnitAgent]:
    """The SelfEx controller: one :class:`SelfExAgent` per unit, each with its own lymphnode.

    Args:
        agent_ids: the units to build.
        topology: the chain (each lymphnode knows its neighbours' ids).
        seed: the run's seed; each lymphnode draws from its own stream (:func:`unit_rng`).
        options: ``"repertoires"``: the pre-experiment's cache file (a path; each unit reads
            its own arrays, with ΔS_exp as ``SelfExConfig.expected_seeding`` reads it) or
            the repertoires in chain order, ready (the pre-experiment's ``repertoires``);
            ``"selfex"``: see :func:`selfex_config_of`.

    Raises:
        ValueError: no repertoires, or a bad SelfEx options.
    """
    selfex = selfex_config_of(options)
    source = options.get("repertoires")
    if source is None:
        raise ValueError("SelfEx needs the pre-experiment's repertoires (options['repertoires'])")
    made: dict[str, UnitAgent] = {}
    for agent in agent_ids:
        unit = topology.index(agent)
        repertoire = _unit_repertoire(source, unit, selfex)
        node = Lymphnode(agent, repertoire, topology, selfex, unit_rng(seed, topology, agent))
        made[agent] = SelfExAgent(agent, node)
    return made


def _unit_repertoire(source: str | os.PathLike | Sequence[Repertoire], unit: int, selfex: SelfExConfig) -> Repertoire:
    if isinstance(source, (str, os.PathLike)):
        means = repertoire_store.load_pattern_means(source)
        return expected_as(repertoire_store.load_unit(source, unit), selfex.expected_seeding,
                           {kind: m[unit] for kind, m in means.items()})
    return source[unit]
