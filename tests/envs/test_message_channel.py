"""The environment's message channel (``message_width``): layout, delivery, errors, the users' tools."""

from __future__ import annotations

import numpy as np
import pytest
import supersuit as ss
from pettingzoo.utils.conversions import aec_to_parallel, parallel_to_aec

from selfex_marl.config import MAX_MESSAGE_WIDTH, ConfigError, CreatureConfig
from selfex_marl.envs import creature_v0
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.observation import (
    OBS_SIZE,
    action_size,
    observation_size,
    received_slot,
    sent_slot,
    with_silence,
)
from selfex_marl.patterns import pattern_actions
from selfex_marl.runtime.runner import run_episode
from tests.envs.test_env_options import pettingzoo_suites

W = 2


def _action(force, to_lower, to_upper):
    return np.array([*force, *to_lower, *to_upper], dtype=np.float32)


# -- layout -------------------------------------------------------------------------------

def test_the_default_has_no_channel():
    env = CreatureEnv(CreatureConfig(n_units=3))
    assert env.action_space("unit_0").shape == (3,)
    assert env.observation_space("unit_0").shape == (OBS_SIZE,)
    assert with_silence(np.ones(3), 0).shape == (3,)


def test_the_layout_by_hand():
    assert action_size(4) == 11 and sent_slot(-1, 4) == slice(3, 7) and sent_slot(+1, 4) == slice(7, 11)
    assert observation_size(1, 4) == 14 + 16 + 8
    assert received_slot(-1, 1, 4) == slice(30, 34) and received_slot(+1, 1, 4) == slice(34, 38)
    np.testing.assert_array_equal(with_silence(np.array([1.0, 2.0, 3.0]), 2), [1, 2, 3, 0, 0, 0, 0])


def test_spaces_say_the_channel():
    env = creature_v0.parallel_env(n_units=3, message_width=4, observe_neighbours=1)
    action, observation = env.action_space("unit_1"), env.observation_space("unit_1")
    assert action.shape == (11,) and np.all(action.low == -1) and np.all(action.high == 1)
    assert observation.shape == (38,)
    heard = slice(30, 38)
    assert np.all(observation.low[heard] == -1) and np.all(observation.high[heard] == 1)
    assert observation.low[14 + 7] == 0 and observation.low[30 - 1] == 0  # the presence flags, not the messages


@pytest.mark.parametrize("value", [-1, MAX_MESSAGE_WIDTH + 1, 1.5, True, "4"])
def test_a_bad_width_is_refused_naming_it(value):
    with pytest.raises(ConfigError, match="message_width"):
        CreatureConfig(message_width=value)


# -- delivery -----------------------------------------------------------------------------

def test_each_cube_hears_its_two_neighbours_in_the_next_step():
    env = creature_v0.parallel_env(n_units=3, message_width=W, max_intervals=2)
    observations, _ = env.reset(seed=0)
    assert all(np.all(o[-2 * W:] == 0) for o in observations.values())  # nothing said yet
    said = {f"unit_{i}": ([0.1 * (i + 1), 0.2], [0.3 * (i + 1), -0.4]) for i in range(3)}
    observations, _, _, _, infos = env.step({a: _action([0, 0, 0], *m) for a, m in said.items()})
    lower, upper = received_slot(-1, 0, W), received_slot(+1, 0, W)
    # unit_1 hears what unit_0 sent up and what unit_2 sent down
    np.testing.assert_allclose(observations["unit_1"][lower], said["unit_0"][1], rtol=1e-6)
    np.testing.assert_allclose(observations["unit_1"][upper], said["unit_2"][0], rtol=1e-6)
    # the ends hear nothing from past the chain; what they sent past it went nowhere
    assert np.all(observations["unit_0"][lower] == 0) and np.all(observations["unit_2"][upper] == 0)
    np.testing.assert_allclose(observations["unit_0"][upper], said["unit_1"][0], rtol=1e-6)
    np.testing.assert_allclose(infos["unit_2"]["message_sent"], [*said["unit_2"][0], *said["unit_2"][1]], rtol=1e-6)
    # only the last step's messages: silence now is heard as zeros
    observations, *_ = env.step({a: np.zeros(3 + 2 * W, np.float32) for a in env.agents})
    assert all(np.all(o[-2 * W:] == 0) for o in observations.values())
    # a reset forgets what was said
    env.step({a: _action([0, 0, 0], [1, 1], [1, 1]) for a in env.agents})
    observations, _ = env.reset(seed=0)
    assert all(np.all(o[-2 * W:] == 0) for o in observations.values())


def test_messages_are_clipped_and_reported():
    env = creature_v0.parallel_env(n_units=2, message_width=1)
    env.reset(seed=0)
    observations, _, _, _, infos = env.step({"unit_0": _action([0, 0, 0], [7.0], [-3.0]),
                                             "unit_1": _action([0, 0, 0], [0.5], [2.0])})
    np.testing.assert_array_equal(infos["unit_0"]["message_sent"], [1.0, -1.0])
    assert observations["unit_1"][-2] == -1.0 and observations["unit_0"][-1] == 0.5


def test_talking_changes_no_physics_and_costs_no_energy():
    forces = pattern_actions("Type4", 4)

    def episode(width, talk):
        env = creature_v0.parallel_env(n_units=4, message_width=width, max_intervals=2)
        env.reset(seed=1)
        rng, out = np.random.default_rng(0), []
        while env.agents:
            phase = env.phase
            actions = {a: np.concatenate([forces[i, phase], rng.uniform(-1, 1, 2 * width) * talk])
                       for i, a in enumerate(env.agents)}
            _, rewards, _, _, infos = env.step(actions)
            out.append((env.unit_positions().tobytes(), tuple(rewards.values()),
                        tuple(i["energy"] for i in infos.values())))
        return out

    assert episode(3, 1.0) == episode(3, 0.0) == episode(0, 0.0)


# -- bad input: named, nothing stepped ----------------------------------------------------

@pytest.mark.parametrize("bad, match", [
    (np.zeros(3, np.float32), r"expected \(7,\) \(the force, then 2 x 2 message floats\)"),
    (_action([0, 0, 0], [np.nan, 0], [0, 0]), "not finite"),
    (_action([0, 0, 0], [0, 0], [np.inf, 0]), "not finite"),
])
def test_a_bad_action_is_refused_before_anything_moves(bad, match):
    env = creature_v0.parallel_env(n_units=3, message_width=W)
    env.reset(seed=0)
    before = env.unit_positions()
    actions = {a: np.zeros(3 + 2 * W, np.float32) for a in env.agents}
    actions["unit_1"] = bad
    with pytest.raises(ValueError, match=match) as caught:
        env.step(actions)
    assert "unit_1" in str(caught.value)
    assert env.steps == 0 and np.array_equal(env.unit_positions(), before)


# -- the users' tools ---------------------------------------------------------------------

@pytest.mark.parametrize("options", [{"message_width": 4}, {"message_width": 2, "observe_neighbours": 1}], ids=str)
def test_pettingzoo_suites_pass_with_the_channel_on(options):
    pettingzoo_suites(**options)


def test_pettingzoo_conversions_keep_the_messages():
    env = aec_to_parallel(parallel_to_aec(creature_v0.parallel_env(n_units=3, message_width=1)))
    env.reset(seed=0)
    observations, *_ = env.step({a: _action([0, 0, 0], [0.5], [-0.5]) for a in env.agents})
    assert observations["unit_1"][-2] == -0.5 and observations["unit_1"][-1] == 0.5


def test_supersuit_vector_env_carries_the_channel():
    vec = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(creature_v0.parallel_env(n_units=3, max_intervals=2, message_width=2)),
        2, num_cpus=0, base_class="gymnasium",
    )
    observations, _ = vec.reset(seed=0)
    assert observations.shape == (6, 18)
    actions = np.zeros((6, 7), np.float32)
    actions[:, 3:] = 0.25
    observations, rewards, *_ = vec.step(actions)
    assert rewards.shape == (6,)
    np.testing.assert_allclose(observations[1, -4:], 0.25)  # the middle cube of the first creature heard both
    vec.close()


def test_every_controller_runs_silent_on_the_channel():
    """The runner's controllers talk on its bus: on the env's channel they say nothing, and the physics is the same."""
    physics = CreatureConfig(n_units=4, max_intervals=3)
    for controller in ("selfex", "Type2"):
        plain = run_episode(controller, physics, seed=0)
        channel = run_episode(controller, CreatureConfig(n_units=4, max_intervals=3, message_width=3), seed=0)
        assert np.array_equal(np.stack(plain.positions), np.stack(channel.positions)), controller
