"""A policy trained on the environment's message channel, run as a controller through the runner.

A policy of ``creature_v0`` with ``message_width = w`` maps one cube's observation, whose
last ``2 w`` entries are what its two chain neighbours sent it in the step before, to
its action: the force, then ``w`` floats to each neighbour (:mod:`selfex_marl.observation`).
:class:`EnvPolicyController` wraps such a policy into a controller factory, one policy
per cube, so that it runs through the runner, in-process or one process per cube.

There the environment's channel stays silent: the runner sends forces only and gives
each agent its observation without the channel's tail, as if ``message_width`` were 0
(:mod:`selfex_marl.runtime.runner`); the bus carries the messages instead. In every
phase each cube:

1. receives the :class:`~selfex_marl.agents.learned.Signal` each neighbour sent in the
   phase before (``round`` that phase) and appends their values to its observation, the
   neighbour towards ``unit_0`` first, as the environment does (zeros at a chain end, in
   the first phase, and from a lost neighbour);
2. runs its policy on that observation;
3. sends each neighbour its message floats, clipped to [-1, 1] as the environment clips
   them, as one ``Signal`` of this phase;
4. returns the force.

So the policy sees, and each neighbour hears, what stepping the environment directly
gives, bit for bit, when the policy returns float32 actions (the action space's dtype;
the runner carries forces as float32).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfex_marl.agents.controller import UnitAgent
from selfex_marl.agents.learned import Signal
from selfex_marl.agents.link import Observe
from selfex_marl.config import MAX_MESSAGE_WIDTH, CreatureConfig
from selfex_marl.messaging.bus import ChainTopology
from selfex_marl.messaging.schema import NO_MESSAGES, MessageSet
from selfex_marl.observation import FORCE, PHASES, action_size, sent_slot

EnvPolicy = Callable[[NDArray[np.float64]], ArrayLike]
"""One cube's policy: its observation (with the received-message tail) -> its action (3 + 2 w floats)."""
PolicyMaker = Callable[[str, Mapping[str, Any]], EnvPolicy]
"""``make_policy(agent_id, options) -> policy``: builds (e.g. loads) the policy of one cube."""


class EnvPolicyAgent(UnitAgent):
    """One cube running its env-trained policy; its messages travel as :class:`Signal`\\ s, one per phase."""

    MESSAGES = MessageSet((Signal,))

    def __init__(self, agent_id: str, topology: ChainTopology, policy: EnvPolicy, message_width: int) -> None:
        super().__init__(agent_id)
        self.policy, self.width = policy, message_width
        index, agents = topology.index(agent_id), topology.agents
        self.sides = {-1: agents[index - 1] if index > 0 else None,
                      +1: agents[index + 1] if index < len(agents) - 1 else None}
        self.heard: dict[str, NDArray[np.float64]] = {}
        """What each neighbour sent in the phase before (none: zeros)."""
        self.outgoing: dict[str, tuple[float, ...]] = {}
        """What :meth:`act` decided to send each neighbour."""
        self.steps = 0
        """Phases answered so far: the interval and phase of the next one."""

    def act(self, observation: NDArray[np.float64]) -> NDArray[np.float64]:
        """The policy's force on ``observation`` followed by what was heard; keeps its messages."""
        silence = np.zeros(self.width)
        observation = np.concatenate([observation, *(self.heard.get(n, silence) for n in self.sides.values())])
        action = checked_action(self.agent_id, self.policy(observation), self.width)
        self.outgoing = {neighbour: tuple(np.clip(action[sent_slot(side, self.width)], -1.0, 1.0).tolist())
                         for side, neighbour in self.sides.items() if neighbour is not None}
        return action[FORCE]

    async def on_observe(self, command: Observe) -> NDArray[np.float64]:
        """Hears the phase before, acts, and sends this phase's messages (module docstring)."""
        interval, phase = divmod(self.steps, 2)
        if self.steps and self.width:
            before, phase_before = divmod(self.steps - 1, 2)
            heard = await self.mailbox.receive(before, PHASES[phase_before])
            self.heard = {m.sender: np.array(m.values) for m in heard}
        force = self.act(command.observation)
        if self.width:
            for neighbour in self.mailbox.neighbours:  # over tcp, the neighbours still linked
                await self.mailbox.send(Signal(self.agent_id, neighbour, interval, PHASES[phase],
                                               self.outgoing[neighbour]))
        self.steps += 1
        return force


class SilentEnvPolicyAgent(EnvPolicyAgent):
    """A cube of a policy trained without the channel (``message_width`` 0): no messages, so no message type."""

    MESSAGES = NO_MESSAGES


def checked_action(agent: str, action: ArrayLike, message_width: int) -> NDArray[np.float64]:
    """``action`` as float64, or raises naming ``agent`` and what is wrong.

    Raises:
        ValueError: not real numbers, not ``3 + 2 * message_width`` of them, or one is NaN or infinite.
    """
    size = action_size(message_width)
    values = np.asarray(action)
    if values.dtype.kind not in "biuf" or values.shape != (size,):
        raise ValueError(f"{agent}'s policy returned {values.dtype} of shape {values.shape}; with message_width "
                         f"{message_width} an action is {size} real numbers (the force, then 2 x {message_width} "
                         "message floats)")
    values = values.astype(np.float64)
    bad = ~np.isfinite(values)
    if bad.any():
        parts = {"the force": FORCE, "the message towards unit_0": sent_slot(-1, message_width),
                 "the message away from unit_0": sent_slot(+1, message_width)}
        where = [name for name, part in parts.items() if bad[part].any()]
        raise ValueError(f"{agent}'s policy returned a non-finite action ({' and '.join(where)}): {values.tolist()}")
    return values


class EnvPolicyController:
    """The controller factory of a policy trained on the environment's channel (module docstring).

    In a module of your own, ``make_agents = EnvPolicyController(make_policy, message_width=4)``
    makes ``selfex --physics message_width=4 run --controller yourmodule:make_agents`` run it
    (over ``--transport tcp`` too: each agent process imports the module and builds its own cube).

    Args:
        make_policy: ``make_policy(agent_id, options) -> policy``, called once per cube, in
            the process of that cube; ``options`` are the run's controller options.
        message_width: the ``message_width`` the policy was trained with.

    Raises:
        ValueError: ``message_width`` is not an int in 0..MAX_MESSAGE_WIDTH, or ``make_policy`` is not callable.
    """

    def __init__(self, make_policy: PolicyMaker, message_width: int) -> None:
        if type(message_width) is not int or not 0 <= message_width <= MAX_MESSAGE_WIDTH:
            raise ValueError(f"message_width must be an int in 0..{MAX_MESSAGE_WIDTH}, got {message_width!r}")
        if not callable(make_policy):
            raise ValueError(f"make_policy must be callable, got {type(make_policy).__name__}")
        self.make_policy, self.message_width = make_policy, message_width

    def prepare(self, physics: CreatureConfig, options: Mapping[str, Any]) -> dict[str, Any]:
        """``options`` as they are, once the creature's ``message_width`` is the policy's.

        Raises:
            ValueError: the creature's ``message_width`` is not the policy's.
        """
        if physics.message_width != self.message_width:
            raise ValueError(f"the policy was trained with message_width {self.message_width}, the creature has "
                             f"{physics.message_width}; run it on its own creature "
                             f"(--physics message_width={self.message_width})")
        return dict(options)

    def __call__(self, agent_ids: Sequence[str], topology: ChainTopology, seed: int,
                 options: Mapping[str, Any]) -> dict[str, UnitAgent]:
        kind = EnvPolicyAgent if self.message_width else SilentEnvPolicyAgent
        return {a: kind(a, topology, self.make_policy(a, options), self.message_width) for a in agent_ids}
