"""The decentralisation kit on the project's own controllers, and on controllers that break each rule."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from selfex_marl.agents.lymphnode import Lymphnode
from selfex_marl.agents.unit_agents import make_selfex_agents
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime import EpisodeRunner, InProcessPool
from selfex_marl.testing import DecentralisationError, check_decentralised, reachable

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
import breakers  # noqa: E402 - importable by name for the agent processes too

SMALL = 4  # the units of conftest's small pre-experiment


@pytest.fixture
def importable(monkeypatch):
    """Makes ``breakers`` importable in agent processes (they inherit the environment)."""
    monkeypatch.setenv("PYTHONPATH", str(HERE))


def test_selfex_is_decentralised_in_process_and_over_tcp(small_pre_experiment):
    report = check_decentralised("selfex", n_units=SMALL, intervals=3, transport="tcp",
                                 config={"repertoires": str(small_pre_experiment.cache_path)})
    assert report.checks == ["references", "traffic", "round trip", "determinism", "tcp"]
    edges = 2 * (SMALL - 1)  # directed neighbour pairs: one signal and two amounts each, every interval
    assert report.messages == 3 * edges * 3
    assert set(report.message_types) == {"Stimulation", "Suppression"}


def test_the_walk_follows_an_agents_own_state_and_stops_there(small_pre_experiment):
    env = CreatureEnv(CreatureConfig(n_units=SMALL, max_intervals=2))
    pool = InProcessPool.from_factory(make_selfex_agents, env.possible_agents, 0,
                                      {"repertoires": small_pre_experiment.repertoires}, record=True)
    EpisodeRunner(env, pool).run("selfex", 0)
    env.close()
    for name, agent in pool.agents.items():
        nodes = [obj.agent_id for obj in reachable(agent) if isinstance(obj, Lymphnode)]
        assert nodes == [name]


@pytest.mark.parametrize("name", PATTERN_NAMES)
def test_the_patterns_are_decentralised(name):
    report = check_decentralised(name, n_units=3, intervals=2)
    assert report.messages == 0 and "determinism" in report.checks


def test_a_pattern_over_tcp_equals_in_process():
    assert check_decentralised("Type4", n_units=3, intervals=2, transport="tcp").checks[-1] == "tcp"


def test_a_controller_that_keeps_the_rules_passes_over_tcp(importable):
    report = check_decentralised("breakers:make_polite", n_units=3, intervals=2, transport="tcp")
    assert report.message_types == {"Ping": 2 * 2 * 2}


@pytest.mark.parametrize(("factory", "check", "says"), [
    (breakers.make_holding_a_neighbour, "references",
     r"unit_0 can reach another agent, unit_1 \(PingAgent\), via unit_0\.peer"),
    (breakers.make_messaging_a_non_neighbour, "run",
     r"unit_0 -> 'unit_2': refused a Ping: not a chain neighbour \(neighbours: \['unit_1'\]\)"),
    (breakers.make_hiding_a_refused_send, "traffic",
     r"the bus refused 2 send\(s\); the first: unit_0 -> 'unit_2': refused a Ping: not a chain neighbour"),
    (breakers.make_sending_an_undeclared_type, "run",
     r"refused a Gossip; only the declared message types \(Ping \(1\); exact types\)"),
    (breakers.make_sharing_a_list, "references",
     r"unit_0 and unit_1 share state: a mutable list that both reach, via unit_0\.log and unit_1\.log"),
    (breakers.make_unseeded, "determinism", r"two runs with seed 0 differ: the measures"),
])
def test_a_controller_that_breaks_a_rule_fails_saying_what_it_did(factory, check, says):
    with pytest.raises(DecentralisationError, match=says) as caught:
        check_decentralised(factory, n_units=3, intervals=2)
    assert caught.value.check == check and isinstance(caught.value, AssertionError)


def test_state_shared_through_a_module_global_shows_over_tcp(importable):
    check_decentralised("breakers:make_module_counter", n_units=3, intervals=2)  # the walk cannot see it...
    with pytest.raises(DecentralisationError, match=r"\[tcp\] .* the tcp run differs from the in-process run"):
        check_decentralised("breakers:make_module_counter", n_units=3, intervals=2, transport="tcp")  # ...tcp does


def test_bad_arguments_are_refused():
    for kwargs, says in [({"n_units": 2}, "n_units must be an int >= 3"), ({"intervals": 0}, "intervals"),
                         ({"transport": "udp"}, "transport must be one of")]:
        with pytest.raises(ValueError, match=says):
            check_decentralised("Type1", **kwargs)
    with pytest.raises(ValueError, match="importable by name"):
        check_decentralised(lambda *a: {}, transport="tcp")
