"""``EnergyBudget``: no cube over its budget per interval, whatever the actions; under it, the env unchanged."""

from __future__ import annotations

import math

import numpy as np
import pytest
import supersuit as ss
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test, parallel_seed_test
from pettingzoo.utils.conversions import parallel_to_aec

from selfex_marl.envs import creature_v0
from selfex_marl.envs.energy_budget import EnergyBudget
from selfex_marl.patterns import pattern_actions

UNITS = 3
component = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
force = st.lists(component, min_size=3, max_size=3)


def _budgeted(budget=1.0, **options):
    return EnergyBudget(creature_v0.parallel_env(n_units=UNITS, max_intervals=4, **options), budget)


@settings(max_examples=25, deadline=None)
@given(forces=st.lists(st.lists(force, min_size=UNITS, max_size=UNITS), min_size=6, max_size=6),
       budget=st.floats(0.01, 2.5))
def test_no_cube_ever_spends_more_than_its_budget_in_an_interval(forces, budget):
    env = _budgeted(budget)
    env.reset(seed=0)
    for step in forces:
        _, _, _, _, infos = env.step({f"unit_{i}": np.array(f, dtype=np.float32) for i, f in enumerate(step)})
        for info in infos.values():
            if "interval_energy" in info:
                assert info["interval_energy"] <= budget
                assert info["budget_left"] == budget
            else:
                assert info["budget_left"] == pytest.approx(budget - info["energy"])


def test_under_the_budget_the_episode_is_the_bare_envs_bit_for_bit():
    """Type3 spends exactly 1 per cube and interval: a budget of 1 changes none of its forces."""
    def episode(env):
        observations, _ = env.reset(seed=3)
        out = [observations]
        for step in range(8):
            actions = {agent: pattern_actions("Type3", UNITS)[i, step % 2].astype(np.float32)
                       for i, agent in enumerate(env.agents)}
            observations, rewards, _, _, infos = env.step(actions)
            out.append((observations, rewards, {a: info["energy"] for a, info in infos.items()}))
        return repr(out)

    bare = creature_v0.parallel_env(n_units=UNITS, max_intervals=4)
    assert episode(_budgeted(1.0)) == episode(bare)


def test_phase_n_gets_what_phase_p_left_and_messages_are_left_alone():
    env = _budgeted(1.0, message_width=2)
    env.reset(seed=0)
    message = [0.5, -0.5, 0.25, 1.0]
    _, _, _, _, infos = env.step({a: np.array([0.6, 0.0, 0.0, *message], np.float32) for a in env.agents})
    assert infos["unit_1"]["energy"] == pytest.approx(0.6, abs=1e-6)
    assert infos["unit_1"]["budget_left"] == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_array_equal(infos["unit_1"]["message_sent"], np.array(message, np.float32))
    _, _, _, _, infos = env.step({a: np.array([0.0, 0.0, -0.8, *message], np.float32) for a in env.agents})
    applied = infos["unit_1"]["applied_force"]
    assert applied[2] == pytest.approx(-0.4, rel=1e-5) and applied[0] == 0.0  # scaled, its direction kept
    assert infos["unit_1"]["interval_energy"] <= 1.0
    np.testing.assert_array_equal(infos["unit_1"]["message_sent"], np.array(message, np.float32))


def test_a_reset_starts_every_budget_again():
    env = _budgeted(1.0)
    env.reset(seed=0)
    env.step({a: np.array([1.0, 0.0, 0.0], np.float32) for a in env.agents})  # phase P spends it all
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.array([0.5, 0.0, 0.0], np.float32) for a in env.agents})
    assert infos["unit_0"]["energy"] == pytest.approx(0.5)


def test_pettingzoo_and_supersuit_take_the_wrapped_env():
    parallel_api_test(_budgeted(1.0), num_cycles=10)
    parallel_api_test(_budgeted(1.0, message_width=2), num_cycles=10)
    parallel_seed_test(lambda: _budgeted(0.5, perturbation_probability=0.5), 6)
    aec = parallel_to_aec(_budgeted(1.0))
    aec.reset(seed=0)
    assert aec.agents == [f"unit_{i}" for i in range(UNITS)]
    vec = ss.pettingzoo_env_to_vec_env_v1(_budgeted(1.0))
    observations, _ = vec.reset(seed=0)
    assert observations.shape[0] == UNITS
    *_, infos = vec.step(np.ones((UNITS, 3), np.float32))
    assert all(info["energy"] <= 1.0 for info in infos)


@pytest.mark.parametrize("action, message", [
    (np.array([np.nan, 0.0, 0.0], np.float32), "unit_0"),
    (np.zeros(5, np.float32), "unit_0"),
])
def test_a_bad_action_gets_the_envs_own_error_and_nothing_is_stepped(action, message):
    env = _budgeted(1.0)
    env.reset(seed=0)
    good = {a: np.zeros(3, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match=message):
        env.step({**good, "unit_0": action})
    with pytest.raises(ValueError, match="unit_9"):
        env.step({**good, "unit_9": np.zeros(3, np.float32)})
    _, _, _, _, infos = env.step(good)
    assert infos["unit_0"]["phase"] == "P" and infos["unit_0"]["interval"] == 0


@pytest.mark.parametrize("budget", [0, -1.0, math.nan, math.inf, True, "1"])
def test_a_bad_budget_is_refused_naming_it(budget):
    with pytest.raises(ValueError, match="energy budget"):
        EnergyBudget(creature_v0.parallel_env(n_units=UNITS), budget)
