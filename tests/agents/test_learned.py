"""The learned controller's network, its message type and the committed default policy."""

from __future__ import annotations

import json

import numpy as np
import pytest

from selfex_marl.agents.learned import (
    INPUTS_BASE,
    LearnedAgent,
    Policy,
    Signal,
    SilentLearnedAgent,
    load_policy,
    make_learned_agents,
    save_policy,
)
from selfex_marl.messaging import ChainTopology, MessageSet
from selfex_marl.observation import CLOCK_INDEX, OBS_SIZE
from selfex_marl.provenance import NUMERIC_PACKAGES
from selfex_marl.runtime.learned import DEFAULT_POLICY, policy_config


def random_policy(hidden=5, width=3, seed=0):
    return Policy.from_flat(np.random.default_rng(seed).normal(0, 1, Policy.size(hidden, width)), hidden, width)


def test_the_shapes_do_not_depend_on_the_chain_and_flat_round_trips():
    policy = random_policy()
    assert policy.inputs == INPUTS_BASE + 6 and policy.outputs == 3 + 6
    assert policy.w1.shape == (5, policy.inputs) and policy.w2.shape == (policy.outputs, 5)
    again = Policy.from_flat(policy.flat(), 5, 3)
    assert np.array_equal(again.flat(), policy.flat())
    with pytest.raises(ValueError, match="weights"):
        Policy.from_flat(policy.flat()[:-1], 5, 3)


def test_the_force_is_at_most_one_in_l1_and_the_network_is_deterministic():
    policy = random_policy(seed=1)
    observation = np.random.default_rng(2).normal(0, 1, OBS_SIZE)
    observation[CLOCK_INDEX] = 1.0
    x = policy.features(observation, (1.0, 0.0), np.ones(3) * 0.5, np.zeros(3))
    assert x.shape == (policy.inputs,)
    force, to_lower, to_upper = policy.forward(x)
    assert force.shape == (3,) and np.abs(force).sum() <= 1.0 + 1e-12
    assert to_lower.shape == to_upper.shape == (3,) and np.all(np.abs(to_lower) <= 1)
    assert all(np.array_equal(a, b) for a, b in zip(policy.forward(x), policy.forward(x.copy())))


def test_the_factory_builds_each_cube_its_own_copy_and_ends_have_one_neighbour():
    topology = ChainTopology([f"unit_{i}" for i in range(4)])
    agents = make_learned_agents(topology.agents, topology, 0, random_policy().to_config())
    assert all(isinstance(a, LearnedAgent) for a in agents.values())
    assert agents["unit_0"].policy is not agents["unit_1"].policy
    assert agents["unit_0"].neighbours == ("unit_1",) and agents["unit_3"].neighbours == ("unit_2",)
    assert agents["unit_1"].neighbours == ("unit_0", "unit_2")
    silent = make_learned_agents(["unit_0"], topology, 0, random_policy(width=0).to_config())
    assert type(silent["unit_0"]) is SilentLearnedAgent and not SilentLearnedAgent.MESSAGES.types


def test_the_signal_round_trips_exactly():
    messages = MessageSet((Signal,))
    signal = Signal("unit_0", "unit_1", 7, "N", (0.1, -1.0, 1 / 3, 2.5e-300))
    assert messages.from_bytes(signal.to_bytes()) == signal
    assert messages.from_dict(json.loads(json.dumps(signal.to_dict()))) == signal


def test_a_policy_file_round_trips_with_its_meta(tmp_path):
    policy = random_policy()
    save_policy(tmp_path / "p.npz", policy, {"generations": 3})
    loaded, meta = load_policy(tmp_path / "p.npz")
    assert np.array_equal(loaded.flat(), policy.flat()) and loaded.width == 3 and meta == {"generations": 3}
    with pytest.raises(ValueError, match="cannot be read"):
        load_policy(tmp_path / "missing.npz")


def test_the_committed_default_policy_loads_and_carries_its_provenance():
    policy, meta = load_policy(DEFAULT_POLICY)
    assert policy.width > 0 and policy.hidden > 0
    assert {"settings", "objective", "generations", "training_seeds", "provenance"} <= set(meta)
    assert set(NUMERIC_PACKAGES) <= set(meta["provenance"])
    config = policy_config({})
    assert config["width"] == policy.width and len(config["weights"]) == policy.flat().size
    with pytest.raises(ValueError, match="unknown learned setting"):
        policy_config({"polcy": "x"})
