"""Runs an episode: the environment on one side, an agent pool on the other.

Every phase each live agent gets its own observation (with the clock) and answers a
force; at the end of every interval each gets its own ΔS and energy, and SelfEx agents
exchange stimulation and suppression with their neighbours before adapting. Agents talk
on the bus only: with the environment's channel on (``message_width > 0``) the runner
sends silence on it and gives each agent its observation without the channel's tail, as
if the width were 0 (an env-trained policy fills the tail from the bus,
:mod:`selfex_marl.agents.env_policy`). Pattern
controllers run through the same runner, so their results are comparable. Where the
agents live (asyncio tasks, OS processes) is the pool's business
(:mod:`selfex_marl.runtime.pool`); the loop is the same.

Nothing waits forever: every reply has a deadline, and an agent that raises closes the
bus (its neighbours stop waiting), stops the episode, and is named in the result, which
keeps every interval measured before. An agent the pool reports lost (an injected kill,
a connection that ended) is passive from then on: zero force, no more commands, and the
run goes on; the event is in :attr:`EpisodeResult.faults` and goes to every observer's
``on_fault``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from selfex_marl.agents.link import EndInterval, Failure, Observe
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.observation import observation_size, with_silence
from selfex_marl.processes import ctrl_c_at_once
from selfex_marl.runtime.metrics import EpisodeMetrics
from selfex_marl.runtime.observer import EpisodeObserver
from selfex_marl.runtime.pool import AgentLink, AgentLost, AgentPool, InProcessPool
from selfex_marl.runtime.registry import BUILTIN, resolve_controller
from selfex_marl.runtime.result import EpisodeResult

CONTROLLERS = tuple(BUILTIN)
"""The built-in controllers' names (any other installed or importable one runs too)."""
_PASSIVE_FORCE = np.zeros(3, dtype=np.float32)
_FAULT_RANK = {"kill": 0, "lost": 0, "neighbour_lost": 1}


class AgentFailed(RuntimeError):
    """An agent raised or did not answer in time."""


class EpisodeRunner:
    """Drives ``env`` with the agents of ``pool``, one per env agent.

    Args:
        env: the creature; its ``max_intervals`` sets the episode length.
        pool: where the agents live (:class:`~selfex_marl.runtime.pool.InProcessPool`, or
            :class:`~selfex_marl.distributed.process_pool.ProcessPool`).
        reply_timeout: seconds to wait for all agents' replies to one command.
        observers: told about every reset, step, interval, fault and the end.
        log: where a lost agent is reported, one line each (or None).
    """

    def __init__(
        self, env: CreatureEnv, pool: AgentPool, reply_timeout: float = 30.0,
        observers: Sequence[EpisodeObserver] = (), log: Callable[[str], None] | None = None,
    ) -> None:
        self.env, self.pool = env, pool
        self.reply_timeout = reply_timeout
        self.observers = tuple(observers)
        self._log = log
        self._links: Mapping[str, AgentLink] = {}
        self._passive: set[str] = set()
        self._events: list[dict[str, Any]] = []
        self._notified = 0

    def run(self, controller: str, seed: int) -> EpisodeResult:
        """Runs one episode to its end or to the first failure; nothing of the pool runs on after it."""
        self._passive, self._events, self._notified = set(), [], 0
        try:
            with ctrl_c_at_once():
                return asyncio.run(self._run(controller, seed))
        finally:
            self.pool.close()

    async def _run(self, controller: str, seed: int) -> EpisodeResult:
        env = self.env
        result = EpisodeResult(controller, seed, EpisodeMetrics(tuple(env.possible_agents)), env.config.cube_edge)
        self._links = await self.pool.start(env.possible_agents, seed)
        try:
            observations, _ = env.reset(seed=seed)
            result.positions.append(env.unit_positions())
            for observer in self.observers:
                observer.on_reset(env)
            # the controllers talk on the bus: the env's channel is silent, and no agent sees its tail
            width, own = env.config.message_width, observation_size(env.config.observe_neighbours)
            while env.agents:
                interval = env.interval  # the env counts the steps; the runner reads it
                if env.phase == 0:
                    await self._begin_interval(interval)
                replies = await self._ask({a: Observe(observations[a][:own]) for a in env.agents}, interval)
                actions = {a: with_silence(replies[a].force if a in replies else _PASSIVE_FORCE, width)
                           for a in env.agents}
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
                        a: EndInterval(interval, infos[a]["delta_s"], infos[a]["interval_energy"],
                                       observations[a][:own])
                        for a in infos
                    }, interval)
                    result.reports.append(reports)
                    for observer in self.observers:
                        observer.on_interval(interval, reports, result.metrics)
        except AgentFailed as exc:
            result.failure = str(exc)
        finally:
            await self.pool.stop([a for a in env.possible_agents if a not in self._passive])
            result.traffic = self.pool.traffic()
            result.faults = self._sorted_events()
            for observer in self.observers:
                observer.on_end(result)
        return result

    async def _begin_interval(self, interval: int) -> None:
        """The per-interval hook: the pool may end agents now (an injected fault)."""
        for lost in await self.pool.begin_interval(interval):
            self._make_passive(lost, interval)
        self._notify()

    async def _ask(self, commands: dict[str, Any], interval: int) -> dict[str, Any]:
        """Sends one command to each live agent; returns their replies, or raises :class:`AgentFailed`."""
        commands = {a: c for a, c in commands.items() if a not in self._passive}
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
                    self.pool.fail(reply)
                    deadline = min(deadline, loop.time() + 1.0)
        if failure is not None:
            raise AgentFailed(f"agent {failure.agent} failed: {failure.error}")
        for agent, reply in list(replies.items()):
            if isinstance(reply, AgentLost):
                del replies[agent]
                self._make_passive(reply, interval)
        self._notify()
        return replies

    def _make_passive(self, lost: AgentLost, interval: int) -> None:
        self._passive.add(lost.agent)
        if self._log is not None:
            self._log(f"environment: {lost.agent} is passive from interval {interval} on: {lost.reason}")
        self._event({"agent": lost.agent, "interval": interval, "kind": lost.kind})

    def _event(self, event: dict[str, Any]) -> None:
        self._events.extend(self.pool.take_events())  # what the agents' side reported first
        self._events.append(event)

    def _notify(self) -> None:
        """Tells the observers about the events since the last call."""
        self._events.extend(self.pool.take_events())
        for event in self._events[self._notified:]:
            for observer in self.observers:
                observer.on_fault(dict(event))
        self._notified = len(self._events)

    def _sorted_events(self) -> list[dict[str, Any]]:
        self._events.extend(self.pool.take_events())
        index = {agent: i for i, agent in enumerate(self.env.possible_agents)}.__getitem__
        return sorted(self._events, key=lambda e: (
            e["interval"], _FAULT_RANK.get(e["kind"], 2), index(e["agent"]), index(e.get("neighbour", e["agent"]))))


def run_episode(
    controller: str, physics: CreatureConfig, seed: int = 0, *, options: Mapping[str, Any] | None = None,
    record_messages: bool = False, observers: Sequence[EpisodeObserver] = (), reply_timeout: float = 30.0,
) -> EpisodeResult:
    """Runs one in-process episode of ``controller``, for ``physics.max_intervals`` intervals.

    Args:
        controller: a name :func:`~selfex_marl.runtime.registry.resolve_controller` knows:
            ``"selfex"``, a pattern, ``"open-loop"``, an installed entry point, or ``"module:factory"``.
        physics: the creature.
        seed: the run's seed (physics perturbations and the controller's own streams).
        options: the controller's options, what its factory gets after its ``prepare``
            (SelfEx: ``"selfex"``, ``"repertoires"``, ``"cache_dir"``; open-loop: ``"forces"``).
        record_messages: keep every message (``result.traffic``).
        observers: told about every reset, step, interval, fault and the end.
        reply_timeout: seconds to wait for all agents' replies to one command.

    Raises:
        ValueError: unknown controller, options it refuses, or a factory that does not
            build one agent per unit.
    """
    found = resolve_controller(controller)
    options = found.prepare(physics, options)
    env = CreatureEnv(physics)
    try:
        pool = InProcessPool.from_factory(found.factory, env.possible_agents, seed, options,
                                          record=record_messages, timeout=reply_timeout,
                                          name=f"controller {controller!r}")
        return EpisodeRunner(env, pool, reply_timeout, observers).run(controller, seed)
    finally:
        env.close()
