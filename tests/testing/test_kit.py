"""The decentralisation kit on the project's own controllers, and on controllers that break each rule."""

from __future__ import annotations

import sys
import tempfile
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
HELPERS = ("breakers", "cheats")
"""This folder's controllers that break or cheat, importable by name while a test runs."""


@pytest.fixture(autouse=True)
def helpers_on_path(monkeypatch):
    """Puts this folder on ``sys.path`` for the test only, and forgets its modules after it."""
    monkeypatch.syspath_prepend(str(HERE))
    before = set(sys.modules)
    yield
    for name in HELPERS:
        if name not in before:
            sys.modules.pop(name, None)

SMALL = 4  # the units of conftest's small pre-experiment


@pytest.fixture
def importable(monkeypatch):
    """Makes ``breakers`` importable in agent processes (they inherit the environment)."""
    monkeypatch.setenv("PYTHONPATH", str(HERE))


def test_selfex_is_decentralised_in_process_and_over_tcp(small_pre_experiment):
    report = check_decentralised("selfex", n_units=SMALL, intervals=3, transport="tcp",
                                 options={"repertoires": str(small_pre_experiment.cache_path)})
    assert report.checks == ["references", "traffic", "round trip", "determinism", "jitter", "tcp"]
    assert report.skipped == {}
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
    report = check_decentralised(name, n_units=3, intervals=2, transport="inprocess", jitter=0)
    assert report.messages == 0 and "determinism" in report.checks
    assert set(report.skipped) == {"jitter", "tcp"} and "transport='inprocess'" in report.skipped["tcp"]


def test_a_pattern_over_tcp_equals_in_process():
    assert check_decentralised("Type4", n_units=3, intervals=2, jitter=0).checks[-1] == "tcp"


def test_a_controller_that_keeps_the_rules_passes_every_check_by_default(importable):
    report = check_decentralised("breakers:make_polite", n_units=3, intervals=2)
    assert report.checks == ["references", "traffic", "round trip", "determinism", "jitter", "tcp"]
    assert report.message_types == {"Ping": 2 * 2 * 2} and report.skipped == {}
    assert "skipped" not in report.summary()


def test_the_report_names_each_check_skipped_and_why():
    report = check_decentralised("Type1", n_units=3, intervals=1, transport="inprocess", jitter=0)
    assert report.checks == ["references", "traffic", "round trip", "determinism"]
    assert report.summary().endswith("; skipped jitter: jitter=0; skipped tcp: " + report.skipped["tcp"])


@pytest.mark.parametrize(("factory", "check", "says"), [
    ("breakers:make_holding_a_neighbour", "references",
     r"unit_0 can reach another agent, unit_1 \(PingAgent\), via unit_0\.peer"),
    ("breakers:make_messaging_a_non_neighbour", "run",
     r"unit_0 -> 'unit_2': refused a Ping: not a chain neighbour \(neighbours: \['unit_1'\]\)"),
    ("breakers:make_hiding_a_refused_send", "traffic",
     r"the bus refused 2 send\(s\); the first: unit_0 -> 'unit_2': refused a Ping: not a chain neighbour"),
    ("breakers:make_sending_an_undeclared_type", "run",
     r"refused a Gossip; only the declared message types \(Ping \(1\); exact types\)"),
    ("breakers:make_sharing_a_list", "references",
     r"unit_0 and unit_1 share state: a mutable list that both reach, via unit_0\.log and unit_1\.log"),
    ("breakers:make_unseeded", "determinism", r"two runs with seed 0 differ: the trajectories, the measures \(to_json\); the first difference at "
     r"interval 0: unit_\d's position after phase P"),
])
def test_a_controller_that_breaks_a_rule_fails_saying_what_it_did(factory, check, says):
    with pytest.raises(DecentralisationError, match=says) as caught:
        check_decentralised(factory, n_units=3, intervals=2, transport="inprocess", jitter=0)
    assert caught.value.check == check and isinstance(caught.value, AssertionError)


@pytest.mark.parametrize(("factory", "check", "says"), [
    ("cheats:make_class_attribute", "references",
     r"unit_0 and unit_1 share state: a mutable dict that both reach, via unit_0\.__class__\.board and "
     r"unit_1\.__class__\.board"),
    ("cheats:make_weakref", "references",
     r"unit_2 can reach another agent, unit_0 \(WeakPeeker\), via unit_2\.source<weakref>\(\)"),
    ("cheats:make_shared_buffer", "references",
     r"unit_0 and unit_1 share state: a mutable ndarray that both reach, via unit_0\.board\.base and "
     r"unit_1\.board\.base"),
    ("cheats:make_oversized_relay", "run",
     r"refused a Relay of 2144 bytes, more than Relay\.MAX_BYTES = 1024"),
    ("cheats:make_module_dict", "jitter",  # unit_2 reads unit_0's number before or after unit_0 wrote it
     r"delayed by a random 0 to 0\.5 s differs: the trajectories, .*; the first difference at interval 0: "
     r"unit_2's position after phase P, x: .*This usually means a timing channel"),
])
def test_a_controller_that_cheats_is_caught_in_process(factory, check, says):
    with pytest.raises(DecentralisationError, match=says) as caught:
        check_decentralised(factory, n_units=3, intervals=2, transport="inprocess")
    assert caught.value.check == check


def test_a_timing_channel_is_caught_by_the_jitter_run():
    check_decentralised("cheats:make_timing_channel", n_units=3, intervals=2, transport="inprocess", jitter=0)
    with pytest.raises(DecentralisationError, match=r"\[jitter\] .* differs: the trajectories, .*; the first "
                                                    r"difference at interval 1: unit_2's position"):
        check_decentralised("cheats:make_timing_channel", n_units=3, intervals=2, transport="inprocess")


def test_state_shared_outside_messages_shows_over_tcp_naming_where_and_why(importable):
    check_decentralised("breakers:make_module_counter", n_units=3, intervals=2, transport="inprocess",
                        jitter=0)  # the walk cannot see a module global...
    with pytest.raises(DecentralisationError, match=(  # ...separate processes do not share it
            r"\[tcp\] .* the tcp run differs from the in-process run: the trajectories, .*; the first difference "
            r"at interval 0: unit_\d's position after phase [PN], [xyz]: .*This usually means state shared outside "
            r"messages, .*: a module-level variable, a class attribute")):
        check_decentralised("breakers:make_module_counter", n_units=3, intervals=2, jitter=0)


def test_an_agent_found_through_gc_is_caught_by_the_default_check(importable):
    with pytest.raises(DecentralisationError,
                       match=r"differs?( from the in-process run)?: .* first difference at interval 0: unit_2's") as caught:
        check_decentralised("cheats:make_gc_lookup", n_units=3, intervals=2)
    assert caught.value.check in ("determinism", "jitter", "tcp")  # tcp; in-process when it finds an earlier run's


def test_a_file_in_the_temporary_directory_is_caught_over_tcp(importable, tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))  # the cheat's board, shared by the in-process runs
    monkeypatch.setattr(tempfile, "tempdir", None)
    check_decentralised("cheats:make_temp_file", n_units=3, intervals=2, transport="inprocess", jitter=0)
    with pytest.raises(DecentralisationError, match=r"\[tcp\] .* first difference at interval 0: unit_2's"):
        check_decentralised("cheats:make_temp_file", n_units=3, intervals=2, jitter=0)  # each agent its own


def test_bad_arguments_are_refused():
    for kwargs, says in [({"n_units": 2}, "n_units must be an int >= 3"), ({"intervals": 0}, "intervals"),
                         ({"transport": "udp"}, "transport must be one of"), ({"jitter": -1}, "jitter must be")]:
        with pytest.raises(ValueError, match=says):
            check_decentralised("Type1", **kwargs)
    with pytest.raises(ValueError, match="importable by name"):
        check_decentralised(lambda *a: {})  # tcp, the default, builds the agents in their own processes
