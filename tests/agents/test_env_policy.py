"""A policy trained on the environment's channel, run through the runner: the same numbers as stepping the env."""

from __future__ import annotations

import re
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from selfex_marl.agents.env_policy import EnvPolicyController
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.observation import PHASES, sent_slot
from selfex_marl.runtime import resolve_controller, run_episode
from selfex_marl.testing import check_decentralised

HERE = Path(__file__).parent
PHYSICS = CreatureConfig(n_units=4, max_intervals=3, message_width=2)


@pytest.fixture(autouse=True)
def policies_on_path(monkeypatch):
    """``env_policies`` importable by name here and in agent processes (they inherit the environment)."""
    monkeypatch.syspath_prepend(str(HERE))
    monkeypatch.setenv("PYTHONPATH", str(HERE))
    yield
    sys.modules.pop("env_policies", None)


def env_direct(physics, seed, name="env_policies:make_agents"):
    """Steps the env with each cube's policy on its own observation: positions, and every message sent by step."""
    controller = resolve_controller(name)
    options = controller.prepare(physics)
    env = CreatureEnv(physics)
    policies = {a: controller.factory.make_policy(a, options) for a in env.possible_agents}
    observations, _ = env.reset(seed=seed)
    positions, sent = [env.unit_positions()], []
    while env.agents:
        observations, _, _, _, infos = env.step({a: policies[a](observations[a]) for a in env.agents})
        positions.append(env.unit_positions())
        sent.append({a: info.get("message_sent") for a, info in infos.items()})
    env.close()
    return np.stack(positions), sent


def expected_signals(sent, agents, width):
    """The Signals the bus should carry: each step's message floats to the chain neighbours that exist."""
    out = []
    for step, messages in enumerate(sent):
        interval, phase = divmod(step, 2)
        for i, agent in enumerate(agents):
            for side, j in ((-1, i - 1), (+1, i + 1)):
                if 0 <= j < len(agents):
                    part = sent_slot(side, width)  # in the action; message_sent is the action less the force
                    out.append((interval, PHASES[phase], agent, agents[j],
                                tuple(messages[agent][part.start - 3:part.stop - 3].tolist())))
    return sorted(out)


def signals(traffic):
    return sorted((m.interval, m.round, m.sender, m.receiver, m.values) for m in traffic)


@pytest.mark.parametrize("physics", [PHYSICS, replace(PHYSICS, observe_neighbours=1)], ids=["own", "neighbours"])
def test_the_runner_and_the_env_agree_step_for_step(physics):
    positions, sent = env_direct(physics, seed=2)
    result = run_episode("env_policies:make_agents", physics, seed=2, record_messages=True)
    assert result.failure is None
    assert np.array_equal(np.stack(result.positions), positions)
    agents = [f"unit_{i}" for i in range(physics.n_units)]
    assert signals(result.traffic) == expected_signals(sent, agents, physics.message_width)
    assert len(result.traffic) == 2 * physics.max_intervals * 2 * (physics.n_units - 1)
    assert all(np.all(m != 0) for m in sent[0].values())  # they do talk


def test_a_policy_trained_without_the_channel_runs_silent():
    physics = CreatureConfig(n_units=3, max_intervals=2)
    positions, _ = env_direct(physics, seed=0, name="env_policies:make_silent")
    result = run_episode("env_policies:make_silent", physics, seed=0, record_messages=True)
    assert np.array_equal(np.stack(result.positions), positions) and result.traffic == ()


def test_what_is_heard_steers_the_creature():
    """So the test above fails if the bus path dropped the messages: a deaf policy moves otherwise."""
    positions, _ = env_direct(PHYSICS, seed=2)
    deaf = run_episode("env_policies:make_deaf", PHYSICS, seed=2)
    assert not np.array_equal(np.stack(deaf.positions), positions)


def test_the_adapter_is_decentralised():
    report = check_decentralised("env_policies:make_agents", n_units=3, intervals=2, jitter=0.05,
                                 physics=CreatureConfig(message_width=2))
    assert report.checks == ["references", "traffic", "round trip", "determinism", "jitter", "tcp"]
    assert report.message_types == {"Signal": 2 * 2 * 2 * 2}  # 2 intervals x 2 phases x 2 links x 2 ways


def test_over_tcp_the_same_numbers():
    from selfex_marl.distributed.process_pool import run_controller_tcp

    physics = CreatureConfig(n_units=3, max_intervals=2, message_width=2)
    positions, sent = env_direct(physics, seed=1)
    result = run_controller_tcp("env_policies:make_agents", physics, seed=1, record_messages=True)
    assert result.failure is None
    assert np.array_equal(np.stack(result.positions), positions)
    assert signals(result.traffic) == expected_signals(sent, ["unit_0", "unit_1", "unit_2"], 2)


# -- bad input: named ---------------------------------------------------------------------

def test_a_width_mismatch_is_refused_before_anything_runs():
    with pytest.raises(ValueError, match="trained with message_width 2, the creature has 0"):
        run_episode("env_policies:make_agents", CreatureConfig(n_units=3, max_intervals=1), seed=0)
    with pytest.raises(ValueError, match="message_width must be an int"):
        EnvPolicyController(lambda a, o: None, -1)


@pytest.mark.parametrize("name, match", [
    ("env_policies:make_wrong_length", r"unit_\d's policy returned float32 of shape \(3,\); with message_width 2 "
                                       r"an action is 7 real numbers"),
    ("env_policies:make_nan_message", r"unit_1's policy returned a non-finite action \(the message towards unit_0\)"),
])
def test_a_bad_action_stops_the_run_naming_the_agent_and_what(name, match):
    result = run_episode(name, PHYSICS, seed=0)
    assert result.failure is not None and re.search(match, result.failure), result.failure
    assert result.metrics.intervals == 0
