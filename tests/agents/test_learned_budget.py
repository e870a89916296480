"""The learned controller's energy budget: no cube ever spends more per interval, by construction."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from selfex_marl.agents.learned import LearnedAgent, Policy, load_policy, save_policy
from selfex_marl.energy import within_budget
from selfex_marl.config import CreatureConfig
from selfex_marl.messaging import ChainTopology
from selfex_marl.observation import CLOCK_INDEX, OBS_SIZE
from selfex_marl.runtime.learned import policy_config
from selfex_marl.runtime.runner import run_episode

finite = st.floats(-1e3, 1e3, allow_nan=False)


def energy(action):
    """What the environment counts: the L1 norm of the float32 action, in float64."""
    return float(np.abs(np.asarray(action, dtype=np.float32), dtype=np.float64).sum())


@given(force=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), allowance=st.floats(0.0, 1.0))
def test_within_budget_never_exceeds_the_allowance_and_leaves_a_force_under_it_alone(force, allowance):
    action = within_budget(np.array(force), allowance)
    assert action.dtype == np.float32 and energy(action) <= allowance
    if energy(force) <= allowance:
        assert np.array_equal(action, np.asarray(force, dtype=np.float32))
    else:  # scaled, not clipped: the direction kept
        assert np.allclose(action * energy(force), np.asarray(force) * energy(action), atol=1e-5)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), budget=st.floats(0.05, 2.0), hidden=st.integers(1, 8),
       scale=st.floats(0.1, 20.0), observations=st.lists(st.lists(finite, min_size=OBS_SIZE, max_size=OBS_SIZE),
                                                         min_size=2, max_size=12))
def test_no_cube_ever_spends_more_than_its_budget_in_an_interval(seed, budget, hidden, scale, observations):
    """Random weights (large ones saturate every output), random observations, phases P, N, P, N, ..."""
    policy = Policy.from_flat(np.random.default_rng(seed).normal(0, scale, Policy.size(hidden, 2)), hidden, 2, budget)
    topology = ChainTopology(["unit_0", "unit_1"])
    agent = LearnedAgent("unit_0", topology, policy)
    spent = []
    for step, observation in enumerate(observations):
        observation = np.array(observation)
        observation[CLOCK_INDEX] = 1.0 if step % 2 == 0 else -1.0
        action = agent.act(observation)
        spent.append(energy(action) + (spent[-1] if step % 2 else 0.0))
    assert max(spent) <= budget


def test_phase_n_gets_what_phase_p_left():
    policy = Policy.from_flat(np.zeros(Policy.size(1, 0)), 1, 0, budget=1.0)
    policy.b2[:] = [3.0, 3.0, 0.0]  # tanh(3) ≈ 0.995 each: an L1 of 2 asked in each phase, scaled to 1
    agent = LearnedAgent("unit_0", ChainTopology(["unit_0"]), policy)
    observation = np.zeros(OBS_SIZE)
    observation[CLOCK_INDEX] = 1.0
    assert energy(agent.act(observation)) == pytest.approx(1.0, abs=1e-5)
    observation[CLOCK_INDEX] = -1.0
    assert energy(agent.act(observation)) == 0.0  # nothing left in this interval
    observation[CLOCK_INDEX] = 1.0
    assert energy(agent.act(observation)) == pytest.approx(1.0, abs=1e-5)  # a new interval


def test_an_episode_under_a_budget_stays_in_it_on_every_interval_and_cube():
    policy = Policy.from_flat(np.random.default_rng(3).normal(0, 5, Policy.size(4, 2)), 4, 2, budget=0.7)
    physics = CreatureConfig(n_units=4, max_intervals=6, reset_noise_scale=1.0)
    result = run_episode("learned", physics, 5, options=policy.to_config())
    per_cube = np.array(result.metrics.unit_energy)
    assert per_cube.shape == (6, 4) and per_cube.max() <= 0.7 and per_cube.max() > 0.6


def test_the_budget_round_trips_through_the_file_and_a_run_can_set_another(tmp_path):
    policy = Policy.from_flat(np.zeros(Policy.size(2, 1)), 2, 1, budget=1.0)
    save_policy(tmp_path / "p.npz", policy, {})
    assert load_policy(tmp_path / "p.npz")[0].budget == 1.0
    assert policy_config({"policy": str(tmp_path / "p.npz")})["budget"] == 1.0
    assert policy_config({"policy": str(tmp_path / "p.npz"), "budget": 0.5})["budget"] == 0.5
    assert "budget" not in Policy.from_flat(np.zeros(Policy.size(2, 1)), 2, 1).to_config()


@pytest.mark.parametrize("budget", [0, -1.0, float("nan"), float("inf"), "1", True])
def test_a_bad_budget_is_refused_naming_it(budget):
    with pytest.raises(ValueError, match="energy budget"):
        Policy.from_flat(np.zeros(Policy.size(1, 0)), 1, 0, budget)
    with pytest.raises(ValueError, match="energy budget"):
        policy_config({"weights": [0.0] * Policy.size(1, 0), "hidden": 1, "width": 0, "budget": budget})
