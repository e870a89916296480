"""A learned modular controller: every cube runs the same small network (numpy only).

One policy for any chain length: a cube's input is its own observation, the clock and
the last message from each chain neighbour, never anything that grows with the chain.

Input (``INPUTS_BASE + 2 * width`` numbers), in this order:

* the cube's orientation (quaternion w, x, y, z, world frame), its linear velocity
  (edges/s) and its angular velocity divided by :data:`ANGULAR_SCALE` (rad/s), from its
  own observation (:mod:`selfex_marl.observation`; its position is left out, so the
  policy does not depend on where in the arena the chain is);
* the clock (+1 phase P, -1 phase N);
* a presence flag per side (1 if the cube has a neighbour towards ``unit_0``, then
  towards the other end; 0 at a chain end or once that neighbour is lost);
* the last message from the neighbour towards ``unit_0``, then from the one towards the
  other end (``width`` floats each; zeros at a chain end, before the first exchange and
  once the neighbour is lost).

Network: one hidden layer of ``hidden`` tanh units, then ``3 + 2 * width`` outputs: the
force (tanh, then scaled down to L1 norm 1 when above it, the environment's rule, so the
force's energy is its L1 norm), the message to the neighbour towards ``unit_0`` and the
one to the other neighbour (tanh each, in [-1, 1]).

Energy budget: a policy with a ``budget`` (energy per cube and interval, e.g. 1, the
cheapest pattern's: Type3's EnC_tot 10 on 10 cubes) can never spend more, by
construction: each cube counts what it has spent since its interval began (phase P), and
scales its force down to what is left (:func:`selfex_marl.energy.within_budget`), so
phase N gets the rest of what phase P did not use. Without one, each phase may spend 1 (2 per interval).

Timing: ``act`` runs the network in every phase on the messages last received; at the
end of every interval the network runs on the end-of-interval observation, the cube
sends its message outputs to its neighbours (one :class:`Signal` each) and keeps what it
receives for the next interval. A policy of width 0 sends nothing (no message type).
"""

from __future__ import annotations

import json
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from selfex_marl.agents.controller import UnitAgent
from selfex_marl.energy import check_budget, within_budget
from selfex_marl.messaging.bus import ChainTopology
from selfex_marl.messaging.schema import NO_MESSAGES, MessageSet, WireMessage
from selfex_marl.observation import ANGULAR_VELOCITY, CLOCK_INDEX, LINEAR_VELOCITY, ORIENTATION, phase_of

INPUTS_BASE = 4 + 3 + 3 + 1 + 2
"""Inputs besides the messages: orientation, linear and angular velocity, clock, two presence flags."""
FORCE_OUTPUTS = 3
ANGULAR_SCALE = 5.0
"""Angular velocities are divided by this (rad/s) before the network sees them."""
MAX_WIDTH = 16
"""The widest message a policy may declare."""
@dataclass(frozen=True, slots=True)
class Signal(WireMessage):
    """A cube's message to one neighbour: ``width`` floats in [-1, 1].

    ``round`` is the phase of ``interval`` after which it was sent: ``learned`` sends once,
    at the interval's end (``"N"``); a policy trained on the environment's channel
    (:mod:`selfex_marl.agents.env_policy`) sends in every phase.
    """

    CODE: ClassVar[int] = 1
    sender: str
    receiver: str
    interval: int
    round: Literal["P", "N"]
    values: tuple[float, ...]


class Policy:
    """The shared network: weights ``w1`` (hidden, inputs), ``b1`` (hidden), ``w2`` (outputs, hidden), ``b2``;
    ``budget``, the energy per cube and interval it may spend (None: 1 per phase).

    Raises:
        ValueError: shapes that do not fit one another, a width outside 0..MAX_WIDTH, a weight that is not
            finite, or a budget that is not a number > 0.
    """

    def __init__(self, w1: NDArray, b1: NDArray, w2: NDArray, b2: NDArray, width: int,
                 budget: float | None = None) -> None:
        self.w1, self.b1, self.w2, self.b2 = (np.array(a, dtype=np.float64) for a in (w1, b1, w2, b2))
        self.width = int(width)
        self.budget = check_budget(budget)
        if not 0 <= self.width <= MAX_WIDTH:
            raise ValueError(f"message width must be in 0..{MAX_WIDTH}, got {width}")
        hidden = self.b1.shape[0] if self.b1.ndim == 1 else -1
        expected = {"w1": (hidden, self.inputs), "b1": (hidden,), "w2": (self.outputs, hidden), "b2": (self.outputs,)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"policy {name} has shape {getattr(self, name).shape}, expected {shape} "
                                 f"(width {self.width}, {hidden} hidden units)")
        if not all(np.isfinite(a).all() for a in (self.w1, self.b1, self.w2, self.b2)):
            raise ValueError("policy weights must be finite")

    @property
    def inputs(self) -> int:
        return INPUTS_BASE + 2 * self.width

    @property
    def outputs(self) -> int:
        return FORCE_OUTPUTS + 2 * self.width

    @property
    def hidden(self) -> int:
        return self.b1.shape[0]

    @staticmethod
    def size(hidden: int, width: int) -> int:
        """How many numbers the weights of a policy of this shape are."""
        inputs, outputs = INPUTS_BASE + 2 * width, FORCE_OUTPUTS + 2 * width
        return hidden * (inputs + 1) + outputs * (hidden + 1)

    @classmethod
    def from_flat(cls, flat: Sequence[float], hidden: int, width: int, budget: float | None = None) -> Policy:
        """The policy whose weights are ``flat`` (w1, b1, w2, b2, each row by row), as :meth:`flat` gives them.

        Raises:
            ValueError: ``flat`` is not :meth:`size` numbers.
        """
        flat = np.asarray(flat, dtype=np.float64).reshape(-1)
        if flat.size != cls.size(hidden, width):
            raise ValueError(f"a policy of {hidden} hidden units and width {width} has {cls.size(hidden, width)} "
                             f"weights, got {flat.size}")
        inputs, outputs = INPUTS_BASE + 2 * width, FORCE_OUTPUTS + 2 * width
        cuts = np.cumsum([hidden * inputs, hidden, outputs * hidden])
        w1, b1, w2, b2 = np.split(flat, cuts)
        return cls(w1.reshape(hidden, inputs), b1, w2.reshape(outputs, hidden), b2, width, budget)

    def flat(self) -> NDArray[np.float64]:
        return np.concatenate([self.w1.ravel(), self.b1, self.w2.ravel(), self.b2])

    def features(self, observation: NDArray, present: tuple[float, float], lower: NDArray, upper: NDArray) -> NDArray:
        """The network's input for one cube (module docstring)."""
        obs = np.asarray(observation, dtype=np.float64)
        return np.concatenate([obs[ORIENTATION], obs[LINEAR_VELOCITY], obs[ANGULAR_VELOCITY] / ANGULAR_SCALE,
                               obs[CLOCK_INDEX:CLOCK_INDEX + 1], present, lower, upper])

    def forward(self, x: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``(force, message to the lower neighbour, message to the upper one)`` for input ``x``."""
        out = np.tanh(self.w2 @ np.tanh(self.w1 @ x + self.b1) + self.b2)
        force = out[:FORCE_OUTPUTS]
        force = force / max(1.0, float(np.abs(force).sum()))
        return force, out[FORCE_OUTPUTS:FORCE_OUTPUTS + self.width], out[FORCE_OUTPUTS + self.width:]

    def to_config(self) -> dict[str, Any]:
        """The policy as a controller options (JSON-ready: it crosses to agent processes over tcp; ``"budget"``
        only if it has one)."""
        budget = {} if self.budget is None else {"budget": self.budget}
        return {"hidden": self.hidden, "width": self.width, "weights": self.flat().tolist(), **budget}


def save_policy(path: str | Path, policy: Policy, meta: Mapping[str, Any]) -> None:
    """Writes ``policy`` to an ``.npz`` with ``meta`` (provenance, objective, ...) as a JSON text array ``meta``
    (and its budget as ``budget``, if it has one)."""
    budget = {} if policy.budget is None else {"budget": np.array(policy.budget)}
    with open(path, "wb") as file:
        np.savez(file, w1=policy.w1, b1=policy.b1, w2=policy.w2, b2=policy.b2, width=np.array(policy.width),
                 meta=np.array([json.dumps(meta, sort_keys=True)]), **budget)


def load_policy(path: str | Path) -> tuple[Policy, dict[str, Any]]:
    """The policy of an ``.npz`` :func:`save_policy` wrote, and its meta.

    Raises:
        ValueError: the file cannot be read or is not a policy (the reason named).
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in ("w1", "b1", "w2", "b2", "width")}
            meta = json.loads(str(data["meta"][0])) if "meta" in data.files else {}
            budget = float(data["budget"]) if "budget" in data.files else None
    except (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise ValueError(f"policy {str(path)!r} cannot be read: {exc}") from None
    return Policy(arrays["w1"], arrays["b1"], arrays["w2"], arrays["b2"], int(arrays["width"]), budget), meta


class LearnedAgent(UnitAgent):
    """One cube running the shared policy; talks to its neighbours with :class:`Signal`."""

    MESSAGES = MessageSet((Signal,))

    def __init__(self, agent_id: str, topology: ChainTopology, policy: Policy, mute: bool = False) -> None:
        super().__init__(agent_id)
        self.policy, self.mute = policy, mute
        index, n = topology.index(agent_id), len(topology.agents)
        self.lower = topology.agents[index - 1] if index > 0 else None
        self.upper = topology.agents[index + 1] if index < n - 1 else None
        self.neighbours = tuple(a for a in (self.lower, self.upper) if a is not None)
        zeros = np.zeros(policy.width)
        self.received = {a: zeros for a in self.neighbours}
        self.spent = 0.0
        """Energy spent since this cube's interval began (phase P), counted only under a budget."""

    def _input(self, observation: NDArray) -> NDArray:
        zeros = np.zeros(self.policy.width)
        present = tuple(1.0 if a is not None and a in self.received else 0.0 for a in (self.lower, self.upper))
        return self.policy.features(observation, present, self.received.get(self.lower, zeros),
                                    self.received.get(self.upper, zeros))

    def act(self, observation: NDArray) -> NDArray[np.float32]:
        force = self.policy.forward(self._input(observation))[0]
        if self.policy.budget is None:
            return force.astype(np.float32)
        if phase_of(observation) == 0:
            self.spent = 0.0
        action = within_budget(force, self.policy.budget - self.spent)
        self.spent += float(np.abs(action, dtype=np.float64).sum())
        return action

    async def end_interval(self, command) -> None:
        if not self.policy.width:
            return None
        _, to_lower, to_upper = self.policy.forward(self._input(command.observation))
        outgoing = {self.lower: to_lower, self.upper: to_upper}
        for neighbour in self.mailbox.neighbours:
            values = np.zeros(self.policy.width) if self.mute else outgoing[neighbour]
            await self.mailbox.send(Signal(self.agent_id, neighbour, command.interval, "N",
                                          tuple(map(float, values))))
        for message in await self.mailbox.receive(command.interval, "N"):
            if len(message.values) != self.policy.width:
                raise ValueError(f"{message.sender} sent {len(message.values)} values; this policy's width is "
                                 f"{self.policy.width}")
            self.received[message.sender] = np.array(message.values)
        return None

    def neighbour_lost(self, neighbour: str) -> None:
        """A lost neighbour becomes a chain end: its presence flag and its message read 0."""
        self.received.pop(neighbour, None)


class SilentLearnedAgent(LearnedAgent):
    """A cube of a policy of width 0: no messages, so no message type."""

    MESSAGES = NO_MESSAGES


def make_learned_agents(agent_ids: Sequence[str], topology: ChainTopology, seed: int,
                        options: Mapping[str, Any]) -> dict[str, UnitAgent]:
    """The factory: one agent per cube, all running the policy of ``options``
    (``"hidden"``, ``"width"``, ``"weights"``, ``"budget"``: :meth:`Policy.to_config`; ``"mute"``: send zeros).

    The policy is deterministic: ``seed`` changes nothing but the start the env draws.

    Raises:
        ValueError: no weights in ``options``, weights of another shape, or a bad budget.
    """
    if "weights" not in options:
        raise ValueError("the learned controller needs a policy: options 'policy' (a file) or 'weights'")
    hidden, width, budget = int(options["hidden"]), int(options["width"]), options.get("budget")
    kind = LearnedAgent if width else SilentLearnedAgent
    # each cube its own copy of the weights: no state shared between agents
    return {a: kind(a, topology, Policy.from_flat(options["weights"], hidden, width, budget),
                    bool(options.get("mute", False))) for a in agent_ids}
