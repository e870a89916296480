"""An example controller for selfex-marl: one phase-coupled oscillator per cube.

Each cube keeps a phase θ. In phase P of the clock it pushes along ±Y by the sign of
cos θ, in phase N along ±Z by the sign of sin θ (paper axes, its own frame): one unit
force per phase, like Table 1's entries, so its energy is 2 per interval. At the end of
every interval it

1. sends its phase to each chain neighbour (one ``Phase`` message each),
2. receives theirs, and moves its phase towards a fixed lag behind each (Kuramoto
   coupling: ``θ += ω + K Σ_j sin(θ_j − θ − ψ)``), so a travelling wave forms along
   the chain,
3. adapts its own frequency ω from its own ΔS: when ΔS fell since the last interval it
   reverses the direction in which it changes ω (a per-cube hill climb).

It knows only its own observation, the clock, its own ΔS and its neighbours' phases.

Config (``selfex run --controller oscillator --controller-config '{"coupling": 0.8}'``):
``coupling`` K (0.5), ``lag`` ψ in radians (π/2), ``frequency`` ω at the start, in
radians per interval (0.6), ``frequency_step`` of the hill climb (0.05).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from selfex_marl.agents.controller import UnitAgent, unit_rng
from selfex_marl.messaging import ChainTopology, MessageSet, WireMessage
from selfex_marl.observation import CLOCK_INDEX

DEFAULTS = {"coupling": 0.5, "lag": math.pi / 2, "frequency": 0.6, "frequency_step": 0.05}


@dataclass(frozen=True, slots=True)
class Phase(WireMessage):
    """A cube's phase at the end of an interval, sent to one neighbour."""

    CODE: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 128  # a 24-byte header and two ids: ample for chains of any length
    sender: str
    receiver: str
    interval: int
    phase: float


class OscillatorAgent(UnitAgent):
    """One cube's oscillator."""

    MESSAGES = MessageSet((Phase,))

    def __init__(self, agent_id: str, neighbours: Sequence[str], phase: float, settings: Mapping[str, float]) -> None:
        super().__init__(agent_id)
        self.neighbours = tuple(neighbours)
        self.phase = phase
        self.frequency = settings["frequency"]
        self.coupling, self.lag, self.step = settings["coupling"], settings["lag"], settings["frequency_step"]
        self._last_delta_s: float | None = None

    def act(self, observation: np.ndarray) -> np.ndarray:
        force = np.zeros(3, dtype=np.float32)
        if observation[CLOCK_INDEX] > 0:  # phase P: ±Y
            force[1] = 1.0 if math.cos(self.phase) >= 0 else -1.0
        else:  # phase N: ±Z
            force[2] = 1.0 if math.sin(self.phase) >= 0 else -1.0
        return force

    async def end_interval(self, command) -> None:
        for neighbour in self.neighbours:
            await self.mailbox.send(Phase(self.agent_id, neighbour, command.interval, self.phase))
        received = await self.mailbox.receive(command.interval)
        pull = sum(math.sin(m.phase - self.phase - self.lag) for m in received)
        if self._last_delta_s is not None and command.delta_s < self._last_delta_s:
            self.step = -self.step
        self._last_delta_s = command.delta_s
        self.frequency += self.step
        self.phase = (self.phase + self.frequency + self.coupling * pull) % (2 * math.pi)


def make_agents(
    agent_ids: Sequence[str], topology: ChainTopology, seed: int, options: Mapping[str, Any],
) -> dict[str, OscillatorAgent]:
    """The controller's factory: one oscillator per cube, each starting at its own random phase.

    Raises:
        ValueError: an unknown option.
    """
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise ValueError(f"unknown oscillator setting(s) {unknown}; known: {sorted(DEFAULTS)}")
    settings = {**DEFAULTS, **{key: float(value) for key, value in options.items()}}
    return {
        agent: OscillatorAgent(agent, topology.neighbours(agent),
                               float(unit_rng(seed, topology, agent).uniform(0.0, 2 * math.pi)), settings)
        for agent in agent_ids
    }
