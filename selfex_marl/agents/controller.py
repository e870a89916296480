"""The public controller API: one agent per unit, built by a factory, driven by the runner.

A controller is a factory ::

    make_agents(agent_ids, topology, seed, options) -> {agent_id: UnitAgent}

that builds the agents of ``agent_ids`` (every unit of the chain in-process; its own unit
only in an agent process of a tcp run). ``topology`` is the whole chain
(:class:`~selfex_marl.messaging.bus.ChainTopology`: ``topology.neighbours(id)``),
``seed`` the run's seed (:func:`unit_rng` gives each unit its own stream, the same in
every transport), ``options`` the controller's options (a JSON-ready mapping over tcp:
it crosses to every agent process).

Each agent subclasses :class:`UnitAgent` and overrides:

* :meth:`UnitAgent.act`: the force for one phase, from the unit's own observation (whose
  last entry, ``observation[CLOCK_INDEX]``, is the clock shared by all units: +1 phase P,
  -1 phase N);
* :meth:`UnitAgent.end_interval` (optional): the end of an interval, with the unit's own
  ΔS and energy (:class:`~selfex_marl.agents.link.EndInterval`); an agent that talks
  sends to and receives from its neighbours here, through :attr:`UnitAgent.mailbox`;
* :meth:`UnitAgent.on_observe` (optional): one phase, around ``act``; an agent that talks in
  every phase exchanges here instead.

An agent that talks declares the message types it exchanges in ``MESSAGES`` (a
:class:`~selfex_marl.messaging.schema.MessageSet`); the runner builds the bus from that
declaration and gives every agent its mailbox (:meth:`UnitAgent.connect`) before the
first command. The bus carries nothing but those types, between chain neighbours only.

An agent must hold no reference to another agent, the environment or the simulator:
only its own state, its mailbox and plain values. ``selfex_marl.testing`` checks this
(and the rest) on any controller.

A factory may also carry, as attributes (every built-in goes through this same door):

* ``run_options``: the names of the run-wide settings it takes into its ``options``
  (:data:`RUN_OPTIONS`: ``"selfex"``, SelfEx's constants from ``selfex --selfex`` and
  ``--selfex-config``; ``"cache_dir"``, the pre-experiment's cache; ``"repertoires"``,
  ``selfex run --repertoires``);
* ``prepare(physics, options) -> options``: called once, in the process that starts the
  run, before any agent is built, with the creature's options; returns the options every
  agent gets, JSON-ready (SelfEx finds or runs its pre-experiment here);
* ``telemetry``: what its agents' reports carry for a recording (:data:`IMMUNE_STATE`:
  concentrations and a selected antibody, drawn as the immune views).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Protocol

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
from selfex_marl.agents.seeding import unit_generator
from selfex_marl.messaging.bus import ChainTopology, Mailbox
from selfex_marl.messaging.schema import NO_MESSAGES, MessageSet


class UnitAgent(ABC):
    """The controller of one unit (subclass it; see the module docstring).

    Args:
        agent_id: the unit's id, e.g. ``"unit_3"``.
    """

    MESSAGES: ClassVar[MessageSet] = NO_MESSAGES
    """The message types the agent exchanges with its neighbours (none by default)."""

    def __init__(self, agent_id: str) -> None:
        self.agent_id = agent_id
        self._mailbox: Mailbox | None = None

    @abstractmethod
    def act(self, observation: NDArray[np.float64]) -> NDArray[np.float32]:
        """Returns the force (3 floats: paper axes, unit frame) for the phase the clock shows.

        Args:
            observation: the unit's own observation (:mod:`selfex_marl.observation`); the
                clock is ``observation[CLOCK_INDEX]``.
        """

    async def on_observe(self, command: Observe) -> NDArray[np.float32]:
        """Returns the force for one phase: :meth:`act`'s on ``command.observation``.

        An agent that talks in every phase, not only at an interval's end, overrides it to
        receive and send through :attr:`mailbox` around ``act``
        (:class:`~selfex_marl.agents.env_policy.EnvPolicyAgent` does).
        """
        return self.act(command.observation)

    async def end_interval(self, command: EndInterval) -> IntervalReport | None:
        """Adapts at the end of an interval; exchanges messages here if the agent talks.

        Args:
            command: the interval's index, the unit's own ΔS and energy, and its
                observation at the end of the interval.

        Returns:
            What to log about the interval (:class:`IntervalReport`), or ``None``.
        """
        return None

    def neighbour_lost(self, neighbour: str) -> None:
        """Hears that ``neighbour``'s link was lost for good (its process died or went silent).

        Called only over a transport that can lose links (``--transport tcp``), between or
        during the agent's receives; from then on the mailbox lists, expects and delivers
        nothing of ``neighbour``. The default does nothing: override it to forget state kept
        per neighbour.
        """

    def connect(self, mailbox: Mailbox) -> None:
        """Gives the agent its mailbox; the runner calls it once, before the first command.

        Raises:
            RuntimeError: the agent has a mailbox already.
            ValueError: the mailbox is another agent's.
        """
        if self._mailbox is not None:
            raise RuntimeError(f"{self.agent_id} has a mailbox already")
        if mailbox.agent != self.agent_id:
            raise ValueError(f"{self.agent_id} was given the mailbox of {mailbox.agent}")
        self._mailbox = mailbox

    @property
    def mailbox(self) -> Mailbox:
        """The agent's only way to its neighbours.

        Raises:
            RuntimeError: the agent declares no message types, or was not connected yet.
        """
        if self._mailbox is None:
            raise RuntimeError(
                f"{self.agent_id} has no mailbox: declare MESSAGES and let the runner connect it"
                if not self.MESSAGES.types else f"{self.agent_id} was not connected to the bus yet")
        return self._mailbox

    async def serve(self, link: QueueLink) -> None:
        """Answers the environment's commands until ``Stop``; a raised error is reported, not lost."""
        try:
            while True:
                command = await link.receive()
                if isinstance(command, Stop):
                    return
                if isinstance(command, Observe):
                    await link.reply(Action(checked_force(await self.on_observe(command))))
                else:
                    report = await self.end_interval(command)
                    if report is not None and not isinstance(report, IntervalReport):
                        raise TypeError(f"end_interval returned a {type(report).__name__}; "
                                        "it must return an IntervalReport or None")
                    await link.reply(IntervalReport() if report is None else report)
        except Exception as exc:  # noqa: BLE001 - any failure becomes a report naming this agent
            await link.reply(Failure(self.agent_id, f"{type(exc).__name__}: {exc}"))
            raise


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def checked_force(force: Any) -> NDArray[np.float32]:
    """``act``'s return value as the (3,) float32 force the environment gets.

    Raises:
        ValueError: it is not 3 real numbers, or one is NaN, infinite or beyond float32's range.
    """
    try:
        values = np.asarray(force)
    except (TypeError, ValueError):  # e.g. a ragged list
        values = np.asarray(None)
    if values.dtype.kind not in "biuf":
        raise ValueError(f"act returned {force!r:.200}; it must return 3 finite numbers")
    values = values.astype(np.float64)
    if values.shape != (3,):
        raise ValueError(f"act returned an array of shape {values.shape}; it must return 3 finite numbers")
    if not (np.isfinite(values).all() and (np.abs(values) <= _FLOAT32_MAX).all()):
        raise ValueError(f"act returned {values.tolist()}; every value must be finite and within float32's "
                         f"range (|x| <= {_FLOAT32_MAX:.3g})")
    return values.astype(np.float32)


RUN_OPTIONS = frozenset({"selfex", "cache_dir", "repertoires"})
"""The run-wide settings a factory may take (its ``run_options``; module docstring)."""
IMMUNE_STATE = "immune"
"""A ``telemetry`` trait: the agents report concentrations and a selected antibody."""


class ControllerFactory(Protocol):
    """``make_agents(agent_ids, topology, seed, options) -> {agent_id: agent}`` (module docstring)."""

    def __call__(
        self, agent_ids: Sequence[str], topology: ChainTopology, seed: int, options: Mapping[str, Any],
    ) -> Mapping[str, UnitAgent]: ...


def unit_rng(seed: int, topology: ChainTopology, agent_id: str) -> np.random.Generator:
    """The random generator of unit ``agent_id`` in a run seeded with ``seed``.

    Its own stream (``SeedSequence(seed).spawn(n)[index]``), the same whether the unit
    runs in-process or in its own process.
    """
    return unit_generator(seed, len(topology.agents), topology.index(agent_id))


def build_agents(
    factory: ControllerFactory, agent_ids: Sequence[str], topology: ChainTopology, seed: int,
    options: Mapping[str, Any], *, name: str = "the controller",
) -> tuple[dict[str, UnitAgent], MessageSet]:
    """Calls ``factory`` and checks what it built; returns the agents and their message set.

    Raises:
        ValueError: the factory raised (its error named), built other agents than asked, something that is not a
            :class:`UnitAgent`, an agent with another id, or agents declaring different
            message sets (each named).
    """
    try:
        agents = factory(list(agent_ids), topology, seed, options)
    except Exception as exc:  # noqa: BLE001 - a broken factory is the user's to see, with its cause
        raise ValueError(f"the factory of {name} failed: {type(exc).__name__}: {exc}") from exc
    if not isinstance(agents, Mapping) or set(agents) != set(agent_ids):
        got = sorted(agents) if isinstance(agents, Mapping) else type(agents).__name__
        raise ValueError(f"{name} built {got}; it must return {{id: agent}} for exactly {list(agent_ids)}")
    declared: dict[MessageSet, list[str]] = {}
    for agent_id in agent_ids:
        agent = agents[agent_id]
        if not isinstance(agent, UnitAgent):
            raise ValueError(f"{name} built a {type(agent).__qualname__} for {agent_id}, not a UnitAgent")
        if agent.agent_id != agent_id:
            raise ValueError(f"{name} built an agent with id {agent.agent_id!r} for {agent_id}")
        if not isinstance(agent.MESSAGES, MessageSet):
            raise ValueError(f"{type(agent).__qualname__}.MESSAGES must be a MessageSet, got {agent.MESSAGES!r}")
        declared.setdefault(agent.MESSAGES, []).append(agent_id)
    if len(declared) > 1:
        sets = "; ".join(f"{ids} declare {messages.describe()}" for messages, ids in declared.items())
        raise ValueError(f"{name}'s agents must declare the same message types: {sets}")
    messages = next(iter(declared)) if declared else NO_MESSAGES
    return {a: agents[a] for a in agent_ids}, messages
