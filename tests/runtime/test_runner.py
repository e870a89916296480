"""The runner and the agents: failures, unknown controllers, the pre-experiment cache, the CLI.

Determinism, the reference walk, the traffic and the round trips of SelfEx and the
patterns are checked by the decentralisation kit (tests/testing/test_kit.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.agents.link import IntervalReport, Stop
from selfex_marl.agents.unit_agents import PatternFactory, UnitAgent, make_selfex_agents
from selfex_marl.cli import main
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.messaging.bus import ChainTopology
from selfex_marl.runtime.pre_experiment import (
    PreExperimentConfig,
    run_pre_experiment,
)
from selfex_marl.runtime import AgentLost, EpisodeObserver, EpisodeRunner, InProcessPool, run_episode

N_UNITS = 4
PHYSICS = CreatureConfig(n_units=N_UNITS, max_intervals=6)


@pytest.fixture(scope="module")
def repertoires(small_pre_experiment):
    return small_pre_experiment.repertoires


class CrashingAgent(UnitAgent):
    """Wraps an agent and raises at the end of a chosen interval."""

    def __init__(self, inner: UnitAgent, crash_at: int) -> None:
        super().__init__(inner.agent_id)
        self.inner, self.crash_at = inner, crash_at

    def act(self, observation):
        return self.inner.act(observation)

    async def end_interval(self, command) -> IntervalReport:
        if command.interval == self.crash_at:
            raise ZeroDivisionError("lymph overflow")
        return await self.inner.end_interval(command)


def test_an_agent_that_raises_stops_the_run_naming_it_and_keeps_the_measured_intervals(repertoires):
    env = CreatureEnv(PHYSICS)
    pool = InProcessPool.from_factory(make_selfex_agents, env.possible_agents, 0, {"repertoires": repertoires},
                                      timeout=5.0)
    agents = pool.agents
    agents["unit_2"] = CrashingAgent(agents["unit_2"], crash_at=3)
    start = time.monotonic()
    result = EpisodeRunner(env, InProcessPool(agents, pool.bus), reply_timeout=5.0).run("selfex", 0)
    assert time.monotonic() - start < 5.0  # bounded: the bus wakes the neighbours at once
    assert "unit_2" in result.failure and "ZeroDivisionError: lymph overflow" in result.failure
    assert result.metrics.intervals == 4  # intervals 0..3 were measured before the crash
    assert result.to_json()["intervals"] == 4 and len(result.to_json()["per_interval"]["energy"]) == 4


class SilentAgent(UnitAgent):
    def act(self, observation):
        return np.zeros(3, np.float32)

    async def end_interval(self, command):
        await __import__("asyncio").sleep(3600)


def test_an_agent_that_never_answers_fails_the_run_in_bounded_time():
    env = CreatureEnv(PHYSICS)
    agents = {a: SilentAgent(a) for a in env.possible_agents}
    start = time.monotonic()
    result = EpisodeRunner(env, InProcessPool(agents), reply_timeout=0.3).run("silent", 0)
    assert time.monotonic() - start < 3.0
    assert "no reply" in result.failure and result.metrics.intervals == 1


def test_unknown_controller_is_refused():
    with pytest.raises(ValueError, match="Type9"):
        run_episode("Type9", PHYSICS)


def test_selfex_finds_its_repertoires_or_refuses_a_file_for_another_creature(small_pre_experiment, tmp_path):
    from selfex_marl.runtime.selfex import SelfExController

    with pytest.raises(ValueError, match="pre-experiment's repertoires"):
        SelfExController()(["unit_0"], ChainTopology(("unit_0", "unit_1")), 0, {})  # the factory alone: none given
    prepared = SelfExController().prepare(CreatureConfig(n_units=4), {"repertoires": small_pre_experiment.cache_path})
    assert prepared["repertoires"] == str(small_pre_experiment.cache_path) and prepared["selfex"]["k_ext"] >= 0
    with pytest.raises(ValueError, match="not a pre-experiment file for this creature"):
        run_episode("selfex", CreatureConfig(n_units=3), options={"repertoires": small_pre_experiment.cache_path})


def test_pre_experiment_is_cached_and_reproducible(tmp_path):
    settings = PreExperimentConfig(intervals_per_pattern=10)
    physics = CreatureConfig(n_units=3)
    first = run_pre_experiment(physics, settings=settings, cache_dir=tmp_path)
    second = run_pre_experiment(physics, settings=settings, cache_dir=tmp_path)
    assert not first.from_cache and second.from_cache and first.cache_path == second.cache_path
    fresh = run_pre_experiment(physics, settings=settings, cache_dir=tmp_path / "other")
    for a, b, c in zip(first.repertoires, second.repertoires, fresh.repertoires):
        assert len(a) == 50
        assert a.conditions.tobytes() == b.conditions.tobytes() == c.conditions.tobytes()
        assert a.expected_distance.tobytes() == c.expected_distance.tobytes()
    other_physics = run_pre_experiment(CreatureConfig(n_units=3, friction=0.9), settings=settings, cache_dir=tmp_path)
    assert other_physics.cache_path != first.cache_path


def test_cli_run_end_to_end(tmp_path):
    out, messages = tmp_path / "run.json", tmp_path / "messages.jsonl"
    command = [sys.executable, "-m", "selfex_marl.cli", "--physics", "n_units=3", "run",
               "--controller", "selfex", "--intervals", "3", "--seed", "1", "--json", str(out),
               "--messages", str(messages), "--cache-dir", str(tmp_path / "cache")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "pre-experiment: ran now" in result.stdout and "interval    2" in result.stdout
    data = json.loads(out.read_text())
    assert set(data) >= {"controller", "seed", "intervals", "energy", "avg_delta_s", "net_travel", "per_interval",
                         "mutations"}
    assert data["controller"] == "selfex" and data["seed"] == 1 and data["intervals"] == 3
    assert set(data["mutations"]) == {"alpha", "beta"}
    lines = [json.loads(line) for line in messages.read_text().splitlines()]
    assert len(lines) == 3 * (2 * 2 + 4 * 2)
    assert all({"interval", "type", "sender", "receiver"} <= set(line) for line in lines)
    again = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert "pre-experiment: cached" in again.stdout
    assert json.loads(out.read_text()) == data  # the same run, from the cache


def test_pre_experiment_cache_key_covers_the_code(monkeypatch):
    from selfex_marl.runtime import pre_experiment

    physics, settings = CreatureConfig(n_units=3), PreExperimentConfig()
    before = pre_experiment.cache_key(physics, settings, SelfExConfig())
    monkeypatch.setattr(pre_experiment, "code_digest", lambda paths: "edited")
    assert pre_experiment.cache_key(physics, settings, SelfExConfig()) != before
    assert pre_experiment.cache_key(physics, settings, SelfExConfig()) == pre_experiment.cache_key(
        replace(physics, max_intervals=7, perturbation_probability=0.3, reward="planar"), settings, SelfExConfig())
    assert pre_experiment.cache_key(replace(physics, friction=0.9), settings, SelfExConfig()) != before


class LosingPool:
    """An agent pool by composition over another: ends one agent at the start of an interval."""

    def __init__(self, inner: InProcessPool, agent: str, interval: int) -> None:
        self.inner, self.agent, self.interval = inner, agent, interval
        self.links = {}

    async def start(self, agents, seed):
        self.links = await self.inner.start(agents, seed)
        return self.links

    async def begin_interval(self, interval):
        if interval != self.interval:
            return ()
        self.links[self.agent].commands.put_nowait(Stop())  # its task ends: the agent is gone
        return (AgentLost(self.agent, "ended by the test", "kill"),)

    def fail(self, failure):
        self.inner.fail(failure)

    def take_events(self):
        return self.inner.take_events()

    async def stop(self, live):
        assert self.agent not in live
        await self.inner.stop(live)

    def traffic(self):
        return self.inner.traffic()

    def close(self):
        self.inner.close()


class Faults(EpisodeObserver):
    def __init__(self) -> None:
        self.events, self.forces = [], []

    def on_step(self, env, infos) -> None:
        self.forces.append({a: info["applied_force"] for a, info in infos.items()})

    def on_fault(self, event) -> None:
        self.events.append(event)


def test_any_pool_drives_the_runner_and_an_agent_it_ends_is_passive_from_then_on():
    env = CreatureEnv(CreatureConfig(n_units=3, max_intervals=3))
    seen = Faults()
    patterns = InProcessPool.from_factory(PatternFactory("Type1"), env.possible_agents, 0, {})
    pool = LosingPool(patterns, "unit_1", interval=1)
    result = EpisodeRunner(env, pool, observers=[seen]).run("Type1", 0)
    env.close()
    assert result.failure is None and result.metrics.intervals == 3
    assert result.faults == seen.events == [{"agent": "unit_1", "interval": 1, "kind": "kill"}]
    assert [sorted(reports) for reports in result.reports] == [
        ["unit_0", "unit_1", "unit_2"], ["unit_0", "unit_2"], ["unit_0", "unit_2"]]
    for step, forces in enumerate(seen.forces):  # two steps per interval; Type1 pushes every unit in phase P
        assert np.any(forces["unit_0"] != 0) or step % 2 == 1
        if step >= 2:
            np.testing.assert_array_equal(forces["unit_1"], np.zeros(3))
    assert np.any(seen.forces[0]["unit_1"] != 0)  # before the fault it played its part


@pytest.mark.parametrize("controller", ["Type1", "Type2", "Type3", "Type4", "Type5", "learned"])
def test_run_prints_and_writes_net_travel_as_computed_by_hand_from_the_trajectory(controller, tmp_path, capsys):
    out, intervals = tmp_path / "run.json", 3
    assert main(["--physics", "n_units=3", "run", "--controller", controller, "--intervals", str(intervals),
                 "--seed", "1", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    positions = run_episode(controller, replace(CreatureConfig(), n_units=3, max_intervals=intervals), 1).positions
    centre = np.mean(positions, axis=1)[:, :2]  # MuJoCo's ground plane is x-y, the paper's X-Z
    by_hand = float(np.hypot(*(centre[-1] - centre[0]))) / CreatureConfig().cube_edge / intervals
    assert len(positions) == 2 * intervals + 1 and by_hand > 0
    assert json.loads(out.read_text())["net_travel"] == pytest.approx(by_hand, rel=1e-12)
    assert f"net travel {by_hand:.4f} edges per interval" in printed
