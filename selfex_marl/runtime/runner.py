"""Runs an episode: the environment on one side, one asyncio task per agent on the other.

Every phase each agent gets its own observation (with the clock) and answers a force;
at the end of every interval each gets its own ΔS and energy, and SelfEx agents exchange
stimulation and suppression with their neighbours over the bus before adapting. Pattern
controllers run through the same runner, so their results are comparable.

Nothing waits forever: every reply has a deadline, and an agent that raises closes the
bus (its neighbours stop waiting), stops the episode, and is named in the result, which
keeps every interval measured before.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from selfex_marl.agents.antibody import Repertoire
from selfex_marl.agents.config import SelfExConfig
from selfex_marl.agents.link import (
    EndInterval,
    Failure,
    IntervalReport,
    Observe,
    QueueLink,
    Stop,
)
from selfex_marl.agents.lymphnode import Lymphnode
from selfex_marl.agents.seeding import unit_generator
from selfex_marl.agents.unit_agents import PatternAgent, SelfExAgent, UnitAgent
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime.metrics import EpisodeMetrics
from selfex_marl.messaging.bus import MessageBus
from selfex_marl.messaging.messages import Message
from selfex_marl.patterns import PATTERN_NAMES, PatternController

OPEN_LOOP = "open-loop"
"""The controller of given per-unit forces, played from the clock alone like a pattern."""
CONTROLLERS = ("selfex", *PATTERN_NAMES, OPEN_LOOP)


class AgentFailed(RuntimeError):
    """An agent raised or did not answer in time."""


class EpisodeObserver:
    """Hooks called by the runner; subclass and override what you need (telemetry does)."""

    def on_reset(self, env: CreatureEnv) -> None:
        """After ``env.reset``."""

    def on_step(self, env: CreatureEnv, infos: dict[str, dict[str, Any]]) -> None:
        """After every ``env.step``."""

    def on_interval(self, interval: int, reports: dict[str, IntervalReport], metrics: EpisodeMetrics) -> None:
        """After every agent has adapted at the end of an interval."""

    def on_end(self, result: "EpisodeResult") -> None:
        """Once, with the final result (also after a failure)."""

    def on_fault(self, event: dict[str, Any]) -> None:
        """When a fault happens (only over the tcp transport, :mod:`selfex_marl.distributed`).

        ``event`` is one entry of :attr:`EpisodeResult.faults`, e.g.
        ``{"agent": "unit_4", "interval": 3, "kind": "kill"}``.
        """


@dataclass
class EpisodeResult:
    """What a run produced. ``to_json`` is deterministic: no wall times."""

    controller: str
    seed: int
    metrics: EpisodeMetrics
    positions: list[NDArray[np.float64]] = field(default_factory=list)
    """Each cube's centre (n, 3), MuJoCo axes, at reset and after every step."""
    reports: list[dict[str, IntervalReport]] = field(default_factory=list)
    traffic: tuple[Message, ...] = ()
    failure: str | None = None
    faults: list[dict[str, Any]] = field(default_factory=list)
    """Agents lost during the run and the links their neighbours gave up (tcp transport only)."""

    def __repr__(self) -> str:
        # short on purpose: asyncio reprs finished tasks (with their result) on shutdown,
        # and the full dataclass repr of thousands of arrays cost ~0.1 s per run
        return (f"EpisodeResult(controller={self.controller!r}, seed={self.seed}, "
                f"intervals={self.metrics.intervals}, failure={self.failure!r})")

    @property
    def mutations(self) -> dict[str, int]:
        """α and β mutations over the creature and the episode."""
        alpha = sum(r.alpha for row in self.reports for r in row.values())
        beta = sum(r.beta for row in self.reports for r in row.values())
        return {"alpha": alpha, "beta": beta}

    def to_json(self) -> dict[str, Any]:
        """The run as ``selfex run --json`` writes it."""
        summary = self.metrics.summary()
        return {
            "controller": self.controller,
            "seed": self.seed,
            "intervals": self.metrics.intervals,
            "energy": summary["energy"],
            "avg_delta_s": summary["avg_delta_s"],
            "per_interval": {"energy": self.metrics.energy, "avg_delta_s": self.metrics.avg_delta_s},
            "mutations": self.mutations,
            "failure": self.failure,
            "physics_error": self.metrics.physics_error,
            "faults": [dict(event) for event in self.faults],
        }


class EpisodeRunner:
    """Drives ``env`` with ``agents`` (one per env agent) connected by ``bus``.

    Args:
        env: the creature; its ``max_intervals`` sets the episode length.
        agents: agent id -> agent; each is given only its link (and its mailbox, by its maker).
        bus: the message bus the agents' mailboxes belong to, or None if none talk.
        reply_timeout: seconds to wait for all agents' replies to one command.
    """

    def __init__(
        self, env: CreatureEnv, agents: dict[str, UnitAgent], bus: MessageBus | None = None,
        reply_timeout: float = 30.0, observers: Sequence[EpisodeObserver] = (),
    ) -> None:
        if set(agents) != set(env.possible_agents):
            raise ValueError(f"agents {sorted(agents)} do not match the env's {env.possible_agents}")
        self.env, self.agents, self.bus = env, agents, bus
        self.reply_timeout = reply_timeout
        self.observers = tuple(observers)
        self._links = {a: QueueLink() for a in env.possible_agents}

    def run(self, controller: str, seed: int) -> EpisodeResult:
        """Runs one episode to its end or to the first failure."""
        return asyncio.run(self._run(controller, seed))

    async def _run(self, controller: str, seed: int) -> EpisodeResult:
        env = self.env
        result = EpisodeResult(controller, seed, EpisodeMetrics(tuple(env.possible_agents)))
        tasks = await self._start_agents()
        try:
            observations, _ = env.reset(seed=seed)
            result.positions.append(env.unit_positions())
            for observer in self.observers:
                observer.on_reset(env)
            while env.agents:
                replies = await self._ask({a: Observe(observations[a]) for a in env.agents})
                actions = {a: reply.force for a, reply in replies.items()}
                observations, _, _, _, infos = env.step(actions)
                result.positions.append(env.unit_positions())
                result.metrics.add_step(infos)
                for observer in self.observers:
                    observer.on_step(env, infos)
                if result.metrics.physics_error:
                    break
                first = next(iter(infos.values()))
                if "delta_s" in first:
                    interval = first["interval"]
                    reports = await self._ask({
                        a: EndInterval(interval, infos[a]["delta_s"], infos[a]["interval_energy"], observations[a])
                        for a in infos
                    })
                    result.reports.append(reports)
                    for observer in self.observers:
                        observer.on_interval(interval, reports, result.metrics)
        except AgentFailed as exc:
            result.failure = str(exc)
        finally:
            await self._stop(tasks)
            self._collect(result)
            for observer in self.observers:
                observer.on_end(result)
        return result

    async def _ask(self, commands: dict[str, Any]) -> dict[str, Any]:
        """Sends one command to each agent; returns their replies, or raises :class:`AgentFailed`."""
        for agent, command in commands.items():
            self._links[agent].commands.put_nowait(command)
        getters = {asyncio.ensure_future(self._links[a].replies.get()): a for a in commands}
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.reply_timeout
        replies: dict[str, Any] = {}
        failure: Failure | None = None
        pending = set(getters)
        while pending:
            done, pending = await asyncio.wait(pending, timeout=max(0.0, deadline - loop.time()),
                                               return_when=asyncio.FIRST_COMPLETED)
            if not done:
                for future in pending:
                    future.cancel()
                silent = sorted(getters[f] for f in pending)
                if failure is not None:
                    break
                raise AgentFailed(f"no reply from {silent} within {self.reply_timeout} s")
            for future in done:
                agent, reply = getters[future], future.result()
                replies[agent] = reply
                if isinstance(reply, Failure) and failure is None:
                    failure = reply  # the first failure is the cause; the rest follow from it
                    if self.bus is not None:
                        self.bus.fail(reply.agent, RuntimeError(reply.error))
                    deadline = min(deadline, loop.time() + 1.0)
        if failure is not None:
            raise AgentFailed(f"agent {failure.agent} failed: {failure.error}")
        return replies

    async def _start_agents(self) -> list[asyncio.Task]:
        """Starts one task per agent serving its link; :meth:`_stop` ends them."""
        return [asyncio.create_task(self.agents[a].serve(self._links[a]), name=a) for a in self.env.possible_agents]

    def _collect(self, result: EpisodeResult) -> None:
        """Adds what the agents' side logged to ``result``: the bus traffic when recording."""
        if self.bus is not None and self.bus.recording:
            result.traffic = self.bus.traffic()

    async def _stop(self, tasks: list[asyncio.Task]) -> None:
        for link in self._links.values():
            link.commands.put_nowait(Stop())
        done, pending = await asyncio.wait(tasks, timeout=1.0)
        for task in pending:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)  # failures were already reported


def make_pattern_agents(name: str, agents: Sequence[str]) -> dict[str, UnitAgent]:
    """One :class:`PatternAgent` per unit, playing pattern ``name``."""
    return {a: PatternAgent(a, PatternController.for_unit(name, i, len(agents))) for i, a in enumerate(agents)}


def make_open_loop_agents(forces: NDArray[np.float64], agents: Sequence[str]) -> dict[str, UnitAgent]:
    """One :class:`PatternAgent` per unit playing ``forces[i]``, (n, 2, 3): unit, phase (P, N), axis."""
    return {a: PatternAgent(a, PatternController(np.array(forces[i], dtype=np.float64))) for i, a in enumerate(agents)}


def make_selfex_agents(
    agents: Sequence[str], repertoires: Sequence[Repertoire], config: SelfExConfig, bus: MessageBus, seed: int,
) -> dict[str, UnitAgent]:
    """One :class:`SelfExAgent` per unit, each with its own lymphnode, generator and mailbox."""
    made: dict[str, UnitAgent] = {}
    for i, agent in enumerate(agents):
        node = Lymphnode(agent, repertoires[i], bus.topology.neighbours(agent), config,
                         unit_generator(seed, len(agents), i))
        made[agent] = SelfExAgent(agent, node, bus.mailbox(agent))
    return made


def run_episode(
    controller: str, config: CreatureConfig, seed: int = 0, *, intervals: int | None = None,
    selfex_config: SelfExConfig | None = None, repertoires: Sequence[Repertoire] | None = None,
    record_messages: bool = False, observers: Sequence[EpisodeObserver] = (), reply_timeout: float = 30.0,
    forces: NDArray[np.float64] | None = None,
) -> EpisodeResult:
    """Runs one episode of ``controller`` (``"selfex"``, a pattern name or ``"open-loop"``).

    Args:
        forces: (n_units, 2, 3) per-unit (P, N) forces, |m|_1 <= 1 per phase; only and
            always with ``controller="open-loop"``.

    Raises:
        ValueError: unknown controller, SelfEx without repertoires, or forces missing,
            misshapen, or given to another controller.
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; choose from {list(CONTROLLERS)}")
    if (forces is not None) != (controller == OPEN_LOOP):
        raise ValueError(f"forces go with controller {OPEN_LOOP!r} and only with it (controller {controller!r})")
    if forces is not None:
        forces = np.asarray(forces, dtype=np.float64)
        if forces.shape != (config.n_units, 2, 3) or not np.all(np.isfinite(forces)):
            raise ValueError(f"forces must be finite with shape {(config.n_units, 2, 3)}, got {forces.shape}")
    if intervals is not None:
        config = replace(config, max_intervals=intervals)
    env = CreatureEnv(config)
    try:
        bus = None
        if controller == "selfex":
            if repertoires is None:
                raise ValueError("SelfEx needs the pre-experiment's repertoires")
            bus = MessageBus(env.possible_agents, record=record_messages, timeout=reply_timeout)
            agents = make_selfex_agents(env.possible_agents, repertoires, selfex_config or SelfExConfig(), bus, seed)
        elif controller == OPEN_LOOP:
            agents = make_open_loop_agents(forces, env.possible_agents)
        else:
            agents = make_pattern_agents(controller, env.possible_agents)
        return EpisodeRunner(env, agents, bus, reply_timeout, observers).run(controller, seed)
    finally:
        env.close()
