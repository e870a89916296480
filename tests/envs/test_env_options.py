"""The options for learners: neighbour observations and seeded starts."""

from __future__ import annotations

import math
from functools import partial
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test, seed_test

from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.envs import creature_v0
from selfex_marl.envs.creature import CreatureEnv, neighbour_poses
from selfex_marl.envs.starts import CUBE_YAW_JITTER, PLAIN_START, SHIFT_JITTER, YAW_JITTER, StartCondition, draw_start
from selfex_marl.observation import (
    NEIGHBOUR_ORIENTATION,
    NEIGHBOUR_POSITION,
    NEIGHBOUR_PRESENT,
    NEIGHBOUR_SIZE,
    OBS_SIZE,
    neighbour_slot,
    observation_size,
)
from selfex_marl.patterns import pattern_actions

OPTIONS = [{"observe_neighbours": 2}, {"reset_noise_scale": 1.0}]
C, S = math.sqrt(0.5), math.sqrt(0.5)  # cos 45°, sin 45°


# -- PettingZoo's suites with each option on ----------------------------------------------

def pettingzoo_suites(**options) -> None:
    """PettingZoo's API, seed and ``max_cycles`` tests on a 3-cube creature with ``options``."""
    parallel_api_test(creature_v0.parallel_env(n_units=3, max_intervals=4, **options), num_cycles=10)
    api_test(creature_v0.env(n_units=3, max_intervals=4, **options), num_cycles=10)
    config = dict(n_units=3, max_intervals=3, perturbation_probability=0.5, **options)
    parallel_seed_test(lambda: creature_v0.parallel_env(**config), 6)
    seed_test(lambda: creature_v0.env(**config), 6)
    max_cycles_test(SimpleNamespace(parallel_env=partial(creature_v0.parallel_env, n_units=3, **options),
                                    env=partial(creature_v0.env, n_units=3, **options)))


@pytest.mark.parametrize("options", OPTIONS, ids=str)
def test_pettingzoo_suites_pass_with_the_option_on(options):
    pettingzoo_suites(**options)


@pytest.mark.parametrize("options", OPTIONS, ids=str)
def test_same_seed_same_episode_bit_for_bit_over_several_steps(options):
    def episode(seed):
        env = creature_v0.parallel_env(n_units=4, max_intervals=3, perturbation_probability=0.5, **options)
        observations, _ = env.reset(seed=seed)
        rng, out = np.random.default_rng(9), [observations]
        while env.agents:
            out.append(env.step({a: rng.uniform(-1, 1, 3) for a in env.agents})[0])
        return [np.stack(list(o.values())).tobytes() for o in out]

    assert episode(3) == episode(3)
    assert episode(3) != episode(4)


@pytest.mark.parametrize("field,value,allowed", [
    ("observe_neighbours", -1, r"\[0, 3\]"), ("observe_neighbours", 4, r"\[0, 3\]"), ("observe_neighbours", 1.0, "int"),
    ("reset_noise_scale", 1.5, r"\[0.0, 1.0\]"), ("reset_noise_scale", -0.1, r"\[0.0, 1.0\]"),
    ("reset_noise_scale", math.inf, "finite"),
])
def test_invalid_option_names_the_field_and_what_is_allowed(field, value, allowed):
    with pytest.raises(ConfigError, match=f"{field}={value!r} is invalid: must .*{allowed}"):
        CreatureConfig(n_units=4, **{field: value})


# -- neighbour observations --------------------------------------------------------------

def test_neighbour_poses_by_hand():
    """Cube 0 turned nose-down 90° about y, cube 1 unturned (stored as the quaternion -1),
    cube 2 a corner further on, turned 90° about z."""
    positions = np.array([[0.0, 0.0, 0.0], [1.2, 0.0, 0.0], [1.2, 1.2, 0.0]])
    quaternions = np.array([[C, 0, S, 0], [-1.0, 0, 0, 0], [C, 0, 0, S]])
    poses = neighbour_poses(positions, quaternions, 2)
    assert poses.shape == (3, 4, NEIGHBOUR_SIZE)

    def slot(cube, hop, side):
        return poses[cube, (neighbour_slot(hop, side).start - OBS_SIZE) // NEIGHBOUR_SIZE]

    # cube 0's z axis points along world +x, so cube 1 is straight along it
    np.testing.assert_allclose(slot(0, 1, 1)[NEIGHBOUR_POSITION], [0, 0, 1.2], atol=1e-12)
    np.testing.assert_allclose(slot(0, 1, 1)[NEIGHBOUR_ORIENTATION], [C, 0, -S, 0], atol=1e-12)  # w >= 0
    np.testing.assert_allclose(slot(0, 2, 1)[NEIGHBOUR_POSITION], [0, 1.2, 1.2], atol=1e-12)
    np.testing.assert_allclose(slot(0, 2, 1)[NEIGHBOUR_ORIENTATION], [0.5, -0.5, -0.5, 0.5], atol=1e-12)
    # cube 2 faces world +y, so cube 1 (world -y of it) is straight behind it
    np.testing.assert_allclose(slot(2, 1, -1)[NEIGHBOUR_POSITION], [-1.2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(slot(2, 1, -1)[NEIGHBOUR_ORIENTATION], [C, 0, 0, -S], atol=1e-12)
    present = poses[:, :, NEIGHBOUR_PRESENT]
    np.testing.assert_array_equal(present, [[0, 1, 0, 1], [1, 1, 0, 0], [1, 0, 1, 0]])
    assert not poses[present == 0].any()  # past the chain's ends: all zeros


def test_env_observes_neighbours_in_the_cubes_frame_and_keeps_its_own_part():
    turn = 0.3
    start = StartCondition(cube_yaws=(0.0, turn, 0.0))
    env = CreatureEnv(CreatureConfig(n_units=3, observe_neighbours=1))
    plain = CreatureEnv(CreatureConfig(n_units=3))
    observations, _ = env.reset(seed=0, options={"start": start})
    own, _ = plain.reset(seed=0, options={"start": start})
    middle = observations["unit_1"]
    assert middle.shape == env.observation_space("unit_1").shape == (observation_size(1),) == (OBS_SIZE + 16,)
    pitch = 1.2
    np.testing.assert_allclose(middle[neighbour_slot(1, 1)],
                               [pitch * math.cos(turn), -pitch * math.sin(turn), 0, math.cos(turn / 2), 0, 0,
                                -math.sin(turn / 2), 1], atol=1e-9)
    np.testing.assert_allclose(middle[neighbour_slot(1, -1)][NEIGHBOUR_POSITION],
                               [-pitch * math.cos(turn), pitch * math.sin(turn), 0], atol=1e-9)
    assert not observations["unit_0"][neighbour_slot(1, -1)].any()
    assert not observations["unit_2"][neighbour_slot(1, 1)].any()
    forces = pattern_actions("Type2", 3)
    for step in range(4):  # the own part and the state are those of the env without neighbours
        assert all(observations[a][:OBS_SIZE].tobytes() == own[a].tobytes() for a in env.agents)
        assert env.state().tobytes() == plain.state().tobytes()
        actions = {a: forces[i, step % 2] for i, a in enumerate(env.possible_agents)}
        observations, own = env.step(actions)[0], plain.step(actions)[0]


def test_neighbour_bounds_are_finite_and_hold_a_bent_chain():
    env = CreatureEnv(CreatureConfig(n_units=4, observe_neighbours=3))
    space = env.observation_space("unit_0")
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    np.testing.assert_array_equal(space.low[OBS_SIZE + NEIGHBOUR_PRESENT::NEIGHBOUR_SIZE], 0.0)
    assert space.high[neighbour_slot(3, 1)][0] == pytest.approx(3 * 1.2 + 0.2)
    observations, _ = env.reset(seed=0)
    forces = pattern_actions("Type1", 4)  # arches the chain
    for step in range(6):
        observations = env.step({a: forces[i, step % 2] for i, a in enumerate(env.agents)})[0]
        assert all(space.contains(o) for o in observations.values())
        poses = np.stack(list(observations.values()))[:, OBS_SIZE:].reshape(4, -1, NEIGHBOUR_SIZE)
        reach = space.high[OBS_SIZE:].reshape(-1, NEIGHBOUR_SIZE)
        assert np.all(np.abs(poses[..., NEIGHBOUR_POSITION]) < reach[:, NEIGHBOUR_POSITION])  # never clipped


# -- starts ------------------------------------------------------------------------------

def noisy(scale=1.0, n_units=4, **config):
    return CreatureEnv(CreatureConfig(n_units=n_units, reset_noise_scale=scale, **config))


def test_seeds_draw_different_starts_and_a_seed_the_same_start_bit_for_bit():
    env = noisy()
    first = env.reset(seed=0)[0]
    qpos = env.data.qpos.copy()
    other = env.reset(seed=1)[0]
    assert first["unit_0"][:7].tobytes() != other["unit_0"][:7].tobytes()
    again = noisy().reset(seed=0)[0]
    assert all(first[a].tobytes() == again[a].tobytes() for a in first)
    env.reset(seed=0)
    assert env.data.qpos.tobytes() == qpos.tobytes()
    assert env.start == draw_start(np.random.default_rng(0), 4)  # drawn first from the seeded generator


def test_noise_zero_is_the_plain_start_exactly():
    env = noisy(0.0)
    observations = [env.reset(seed=seed)[0] for seed in (0, 1)]
    assert env.start is PLAIN_START
    assert env.data.qpos.tobytes() == env.model.qpos0.tobytes()
    data = mujoco.MjData(env.model)
    mujoco.mj_forward(env.model, data)  # the model's own start, as a bare MuJoCo loop has it
    assert env.data.xpos.tobytes() == data.xpos.tobytes() and env.data.xquat.tobytes() == data.xquat.tobytes()
    assert all(observations[0][a].tobytes() == observations[1][a].tobytes() for a in env.possible_agents)


@pytest.mark.parametrize("scale", [0.25, 1.0])
def test_the_draw_stays_within_the_scaled_jitter(scale):
    rng = np.random.default_rng(4)
    for start in (draw_start(rng, 10, scale) for _ in range(50)):
        assert abs(start.yaw) <= scale * YAW_JITTER and max(map(abs, start.shift)) <= scale * SHIFT_JITTER
        assert len(start.cube_yaws) == 10 and max(map(abs, start.cube_yaws)) <= scale * CUBE_YAW_JITTER


def test_the_largest_jitter_leaves_the_chain_inside_the_tightest_arena():
    length = 10 * 1.2
    env = noisy(n_units=10, arena_size=length + 2.001)
    extreme = StartCondition(yaw=YAW_JITTER, shift=(SHIFT_JITTER, SHIFT_JITTER), cube_yaws=(CUBE_YAW_JITTER,) * 10)
    env.reset(seed=0, options={"start": extreme})
    walls = {env.model.geom(f"wall_{side}").id for side in ("east", "west", "north", "south")}
    assert not {g for c in env.data.contact[:env.data.ncon] for g in (c.geom1, c.geom2)} & walls
    assert np.abs(env.unit_positions()[:, :2]).max() + math.sqrt(0.5) < env.config.arena_half


def test_an_explicit_start_moves_the_creature_rigidly_and_draws_nothing():
    env = noisy()
    plain = env.reset(seed=0, options={"start": PLAIN_START})[0]
    assert env.start is PLAIN_START
    before, contacts = env.unit_positions(), env.data.ncon
    start = StartCondition(yaw=math.pi / 2, shift=(0.5, -0.25))
    moved = env.reset(seed=0, options={"start": start})[0]
    assert env.start is start
    after = env.unit_positions()
    np.testing.assert_allclose(after[:, 0], -before[:, 1] + 0.5, atol=1e-12)
    np.testing.assert_allclose(after[:, 1], before[:, 0] - 0.25, atol=1e-12)
    np.testing.assert_allclose(moved["unit_0"][4:7], after[0])  # the observation shows the start
    np.testing.assert_allclose(env.data.xmat[env.model.body("unit_0").id].reshape(3, 3)[:, 0], [0, 1, 0], atol=1e-12)
    assert env.data.ncon == contacts  # still resting on the floor, touching nothing else
    assert plain["unit_0"][4:7].tolist() == before[0].tolist()


@pytest.mark.parametrize("start", ["plain", StartCondition(cube_yaws=(0.1,) * 3)], ids=["not a start", "3 yaws"])
def test_a_bad_start_is_refused_before_anything_changes(start):
    env = noisy()
    env.reset(seed=0)
    qpos, drawn = env.data.qpos.copy(), env.start
    with pytest.raises(ValueError, match="StartCondition with 0 or 4 cube_yaws"):
        env.reset(seed=5, options={"start": start})
    assert env.data.qpos.tobytes() == qpos.tobytes() and env.start is drawn and env.agents


def test_every_controller_starts_where_the_seed_says_patterns_included():
    from selfex_marl.experiments.baselines import run_pattern

    config = CreatureConfig(n_units=4, max_intervals=1, reset_noise_scale=1.0)
    runs = [run_pattern("Type2", config, seed).summary()["avg_delta_s"] for seed in (0, 0, 1)]
    assert runs[0] == runs[1] != runs[2]
