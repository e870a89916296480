"""The PettingZoo environment: API conformance, determinism, frames, failures."""

from __future__ import annotations

import warnings

import mujoco
import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
)

from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.envs import creature_v0
from selfex_marl.envs.creature import CLOCK_INDEX, OBS_SIZE, CreatureEnv
from selfex_marl.envs.mujoco_engine import CHUNK_STEPS
from selfex_marl.patterns import PATTERN_NAMES, TABLE_1_ENERGY, pattern_actions


def zero_actions(env):
    return {a: np.zeros(3, np.float32) for a in env.agents}


@pytest.mark.parametrize("n_units", [10, 3])
def test_pettingzoo_parallel_api(n_units):
    parallel_api_test(creature_v0.parallel_env(n_units=n_units, max_intervals=4), num_cycles=10)


@pytest.mark.parametrize("n_units", [10, 3])
def test_pettingzoo_aec_api(n_units):
    api_test(creature_v0.env(n_units=n_units, max_intervals=4), num_cycles=10)


def test_pettingzoo_seed_tests():
    parallel_seed_test(lambda: creature_v0.parallel_env(n_units=3, max_intervals=3, perturbation_probability=0.5), 6)
    seed_test(lambda: creature_v0.env(n_units=3, max_intervals=3, perturbation_probability=0.5), 6)


def test_pettingzoo_render_test(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # human mode without a display warns
        render_test(lambda render_mode=None: creature_v0.env(n_units=3, max_intervals=2, render_mode=render_mode))


def test_pettingzoo_max_cycles_test():
    max_cycles_test(creature_v0)


def test_max_cycles_counts_steps_not_intervals():
    env = creature_v0.parallel_env(n_units=2, max_cycles=3, max_intervals=50)
    env.reset(seed=0)
    for step in range(3):
        _, _, _, truncations, infos = env.step(zero_actions(env))
        assert all(truncations.values()) == (step == 2)
    assert infos["unit_0"]["phase"] == "P" and "delta_s" not in infos["unit_0"]  # mid-interval
    assert env.agents == []
    assert creature_v0.parallel_env(n_units=2, max_intervals=7).max_cycles == 14


@pytest.mark.parametrize("value", [0, -1, 2.5, True, "4"])
def test_bad_max_cycles_is_refused(value):
    with pytest.raises(ValueError, match="max_cycles"):
        creature_v0.parallel_env(n_units=2, max_cycles=value)


def test_render_fps_plays_one_frame_per_step_at_simulated_speed():
    assert creature_v0.parallel_env(n_units=2).metadata["render_fps"] == 1.0  # a phase is 1 s
    assert creature_v0.parallel_env(n_units=2, t_eval=0.5).metadata["render_fps"] == 4.0
    assert CreatureEnv.metadata["render_fps"] == 1.0  # the class's own dict is not changed per env


def test_raw_env_is_the_unwrapped_aec_env():
    aec = creature_v0.raw_env(n_units=2)
    assert isinstance(aec.unwrapped, CreatureEnv)
    assert aec.unwrapped.config.n_units == 2


def run_episode(seed, actions_seed, **config):
    env = creature_v0.parallel_env(**config)
    observations, _ = env.reset(seed=seed)
    rng = np.random.default_rng(actions_seed)
    trajectory = [np.stack([observations[a] for a in env.possible_agents])]
    while env.agents:
        actions = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
        observations, rewards, _, _, infos = env.step(actions)
        trajectory.append(np.stack([observations[a] for a in env.possible_agents]))
        trajectory.append(np.array([rewards[a] for a in env.possible_agents]))
    return trajectory


def test_same_seed_same_actions_identical_episode_bit_for_bit():
    config = dict(n_units=5, max_intervals=6, perturbation_probability=0.5)
    first, second = run_episode(3, 7, **config), run_episode(3, 7, **config)
    assert len(first) == len(second) == 1 + 2 * 2 * 6
    for a, b in zip(first, second):
        assert a.tobytes() == b.tobytes()
    other = run_episode(4, 7, **config)  # the seed drives the perturbations
    assert any(a.tobytes() != b.tobytes() for a, b in zip(first, other))


@pytest.mark.parametrize("t_eval", [2.0, 2.5])  # 200 steps a phase, and 250: more than CHUNK_STEPS
def test_env_adds_nothing_to_the_physics_of_a_bare_mujoco_loop(t_eval):
    """Without perturbations the env's state equals a bare mj_step loop's, bit for bit."""
    config = CreatureConfig(n_units=4, max_intervals=3, t_eval=t_eval)
    assert t_eval == 2.0 or config.steps_per_phase > CHUNK_STEPS
    env = CreatureEnv(config)
    env.reset(seed=0)
    model, data = env.model, mujoco.MjData(env.model)
    forces = pattern_actions("Type2", 4)
    for step in range(6):
        env.step({a: forces[i, step % 2] for i, a in enumerate(env.possible_agents)})
        data.ctrl[:] = forces[:, step % 2].ravel()
        mujoco.mj_step(model, data, nstep=config.steps_per_phase)
        assert env.data.qpos.tobytes() == data.qpos.tobytes()


def test_observation_layout_and_clock():
    env = creature_v0.parallel_env(n_units=3)
    observations, infos = env.reset(seed=0)
    assert set(observations) == {"unit_0", "unit_1", "unit_2"}
    obs = observations["unit_1"]
    assert obs.shape == (OBS_SIZE,) and obs.dtype == np.float64
    np.testing.assert_allclose(obs[0:4], [1, 0, 0, 0], atol=1e-9)  # at rest, unrotated
    np.testing.assert_allclose(obs[4:7], env.data.xpos[env.model.body("unit_1").id])
    assert obs[CLOCK_INDEX] == 1.0  # the first step is phase P
    observations, _, _, _, infos = env.step(zero_actions(env))
    assert infos["unit_0"]["phase"] == "P" and observations["unit_0"][CLOCK_INDEX] == -1.0
    observations, _, _, _, infos = env.step(zero_actions(env))
    assert infos["unit_0"]["phase"] == "N" and infos["unit_0"]["interval"] == 0
    assert observations["unit_0"][CLOCK_INDEX] == 1.0
    assert "delta_s" in infos["unit_0"] and "interval_energy" in infos["unit_0"]


def test_velocities_match_mujoco_object_velocity():
    env = creature_v0.parallel_env(n_units=3)
    env.reset(seed=0)
    forces = pattern_actions("Type5", 3)
    observations, *_ = env.step({a: forces[i, 0] for i, a in enumerate(env.agents)})
    velocity = np.zeros(6)
    body = env.model.body("unit_2").id
    mujoco.mj_objectVelocity(env.model, env.data, mujoco.mjtObj.mjOBJ_BODY, body, velocity, 0)
    np.testing.assert_allclose(observations["unit_2"][10:13], velocity[:3], atol=1e-12)
    np.testing.assert_allclose(observations["unit_2"][7:10], velocity[3:], atol=1e-12)


def test_observation_bounds_are_finite_and_observations_are_clipped_to_them():
    env = creature_v0.parallel_env(n_units=3, viscosity=0.0)
    space = env.observation_space("unit_0")
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    reach = 40.0 / 2 + 3 * 1.2  # half the arena plus the chain's length
    np.testing.assert_array_equal(space.high, [1] * 4 + [reach] * 3 + [10.0] * 3 + [20.0] * 3 + [1])
    np.testing.assert_array_equal(space.low, -space.high)
    assert np.all(np.isfinite(env.state_space.low)) and env.state_space.shape == (3 * 13 + 1,)
    env.reset(seed=0)
    env.data.qpos.reshape(3, 7)[:, 2] = 1000.0  # every free cube far above the arena, flying along +x at 50 edges/s
    env.data.qvel.reshape(3, 6)[:, 0] = 50.0
    observations, *_ = env.step(zero_actions(env))
    obs = observations["unit_0"]
    assert obs[6] == reach and obs[7] == 10.0  # clipped to the bounds
    assert env.unit_positions()[0, 2] > 990.0  # the simulation itself is not clipped
    assert all(space.contains(o) for o in observations.values())
    assert env.state_space.contains(env.state())


@pytest.mark.parametrize("name", PATTERN_NAMES)
def test_patterns_stay_well_inside_the_observation_bounds(name):
    env = creature_v0.parallel_env(max_intervals=10)
    env.reset(seed=0)
    high = env.observation_space("unit_0").high
    forces = pattern_actions(name, 10)
    while env.agents:
        observations, *_ = env.step({a: forces[i, 0 if env.clock > 0 else 1]
                                     for i, a in enumerate(env.agents)})
        for obs in observations.values():
            assert np.all(np.abs(obs[4:13]) < high[4:13] / 2)


def test_observations_do_not_share_memory():
    env = creature_v0.parallel_env(n_units=2)
    observations, _ = env.reset(seed=0)
    observations["unit_0"][:] = 99.0
    assert not np.any(env.state() == 99.0)
    assert not np.shares_memory(env.state(), env.data.qpos)


def test_state_is_the_whole_creature():
    env = creature_v0.parallel_env(n_units=4)
    observations, _ = env.reset(seed=0)
    state = env.state()
    assert state.shape == env.state_space.shape == (4 * 13 + 1,)
    np.testing.assert_array_equal(state[13:26], observations["unit_1"][:13])
    assert state[-1] == 1.0


def test_force_in_the_cube_frame_moves_a_rotated_cube_the_right_way():
    """A rotated creature pushed along its own +X moves along the rotated axis in the world."""
    env = creature_v0.parallel_env(n_units=2, friction=0.05, floor_friction=0.05, force_scale=20.0)
    env.reset(seed=0)
    cubes = env.data.qpos.reshape(2, 7)  # one free joint per cube: position, then quaternion
    cubes[:, :2] = np.column_stack([-cubes[:, 1], cubes[:, 0]])  # the whole chain turned 90° about the vertical
    cubes[:, 3:] = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]
    mujoco.mj_forward(env.model, env.data)
    start = env.data.xpos[1:].copy()
    env.step({a: np.array([1, 0, 0], np.float32) for a in env.agents})  # paper +X
    moved = env.data.xpos[1:] - start
    assert np.all(moved[:, 1] > 0.1)  # local x is world +y after the turn
    assert np.all(np.abs(moved[:, 0]) < 0.01 * moved[:, 1])

    env.reset(seed=0)
    start = env.data.xpos[1:].copy()
    env.step({a: np.array([0, 0, 1], np.float32) for a in env.agents})  # paper +Z = MuJoCo -y
    assert np.all(env.data.xpos[1:, 1] - start[:, 1] < -0.1)


def test_upward_force_lifts():
    env = creature_v0.parallel_env(n_units=2, force_scale=30.0)
    env.reset(seed=0)
    env.step({a: np.array([0, 1, 0], np.float32) for a in env.agents})  # paper +Y = up
    assert np.all(env.data.xpos[1:, 2] > 1.0)


def test_l1_norm_above_one_is_scaled_down_and_reported():
    env = creature_v0.parallel_env(n_units=2)
    env.reset(seed=0)
    actions = {"unit_0": np.array([1, 1, 0], np.float32), "unit_1": np.array([0.2, 0, -0.3], np.float32)}
    _, _, _, _, infos = env.step(actions)
    np.testing.assert_allclose(infos["unit_0"]["applied_force"], [0.5, 0.5, 0.0])
    assert infos["unit_0"]["energy"] == pytest.approx(1.0)
    np.testing.assert_allclose(infos["unit_1"]["applied_force"], [0.2, 0.0, -0.3], rtol=1e-6)
    assert infos["unit_1"]["energy"] == pytest.approx(0.5)
    np.testing.assert_allclose(env.data.ctrl[:3], [0.5, 0.5, 0.0])


def test_reward_is_the_fitness_of_the_interval_paid_at_its_n_step():
    env = creature_v0.parallel_env(n_units=3)
    env.reset(seed=0)
    start = env.unit_positions()
    forces = pattern_actions("Type5", 3)
    _, p_rewards, _, _, _ = env.step({a: forces[i, 0] for i, a in enumerate(env.agents)})
    assert p_rewards == {a: 0.0 for a in env.possible_agents}
    _, rewards, _, _, infos = env.step({a: forces[i, 1] for i, a in enumerate(env.agents)})
    moved = np.linalg.norm(env.unit_positions() - start, axis=1)
    for i, agent in enumerate(env.possible_agents):
        expected = moved[i] / (1 + infos[agent]["interval_energy"])  # eq. 1(b), by hand
        assert rewards[agent] == pytest.approx(expected, rel=1e-12) and expected > 0.005


def test_delta_s_is_the_distance_from_the_intervals_start_to_its_end():
    env = creature_v0.parallel_env(n_units=3)
    env.reset(seed=0)
    forces = pattern_actions("Type5", 3)
    phases, intervals = [], []
    for step in range(4):
        if step % 2 == 0:
            start = env.unit_positions()
        _, _, _, _, infos = env.step({a: forces[i, step % 2] for i, a in enumerate(env.agents)})
        phases.append(infos["unit_0"]["phase"])
        intervals.append(infos["unit_0"]["interval"])
    end = env.unit_positions()
    for i, agent in enumerate(env.possible_agents):
        assert infos[agent]["delta_s"] == pytest.approx(np.linalg.norm(end[i] - start[i]), rel=1e-12)
        assert infos[agent]["delta_s"] > 0.01  # Type5 moves every unit
    assert phases == ["P", "N", "P", "N"] and intervals == [0, 0, 1, 1]


def test_action_space_is_the_papers_unit_box():
    space = creature_v0.parallel_env(n_units=2).action_space("unit_1")
    assert space.shape == (3,) and space.dtype == np.float32
    assert np.all(space.low == -1.0) and np.all(space.high == 1.0)


def test_planar_reward_pays_nothing_for_lifting_off():
    lift = {a: np.array([0, 1, 0], np.float32) for a in ("unit_0", "unit_1")}  # paper +Y = up
    rewards = {}
    for reward in ("paper", "planar"):
        env = creature_v0.parallel_env(n_units=2, force_scale=30.0, reward=reward)
        env.reset(seed=0)
        start = env.unit_positions()
        env.step(lift)
        _, rewards[reward], _, _, infos = env.step(lift)
        moved = env.unit_positions() - start
        expected = {"paper": np.linalg.norm(moved, axis=1), "planar": np.linalg.norm(moved[:, :2], axis=1)}[reward]
        for i, agent in enumerate(env.possible_agents):
            assert rewards[reward][agent] == pytest.approx(expected[i] / (1 + infos[agent]["interval_energy"]))
    assert all(rewards["paper"][a] > 0.5 for a in rewards["paper"])  # it rose by more than 1.5 edges
    assert all(rewards["planar"][a] < 0.05 * rewards["paper"][a] for a in rewards["paper"])


def test_a_move_undone_within_the_interval_earns_nothing():
    """A hop (up in P, back down in N) pays the per-phase displacement twice; eq. 1(b) pays its ΔS."""
    env = creature_v0.parallel_env(n_units=2, force_scale=30.0, viscosity=1.0)  # little drag: it falls back
    env.reset(seed=0)
    start = env.unit_positions()
    env.step({a: np.array([0, 1, 0], np.float32) for a in env.agents})
    high = env.unit_positions()
    _, rewards, _, _, infos = env.step({a: np.zeros(3, np.float32) for a in env.agents})  # falls back
    end = env.unit_positions()
    for i, agent in enumerate(env.possible_agents):
        up, down = np.linalg.norm(high[i] - start[i]), np.linalg.norm(end[i] - high[i])
        assert up > 1.0 and down > 0.3 * up  # it rose, and fell back part of the way
        assert rewards[agent] == pytest.approx(infos[agent]["delta_s"] / 2)  # EnC = 1: only the net ΔS pays
        assert rewards[agent] < 0.5 * (up / 2 + down)  # what paying each phase's displacement would give


def test_planar_reward_keeps_the_papers_delta_s_in_infos():
    infos = {}
    for reward in ("paper", "planar"):
        env = creature_v0.parallel_env(n_units=3, reward=reward)
        env.reset(seed=0)
        forces = pattern_actions("Type5", 3)
        for step in range(2):
            _, _, _, _, infos[reward] = env.step({a: forces[i, step] for i, a in enumerate(env.agents)})
    assert [i["delta_s"] for i in infos["paper"].values()] == [i["delta_s"] for i in infos["planar"].values()]


@pytest.mark.parametrize("name", PATTERN_NAMES)
def test_table_1_energies_per_interval(name):
    env = CreatureEnv(CreatureConfig(max_intervals=2))
    env.reset(seed=0)
    forces = pattern_actions(name, env.config.n_units)
    energies, step = [], 0
    while env.agents:
        _, _, _, _, infos = env.step({a: forces[i, step % 2] for i, a in enumerate(env.possible_agents)})
        step += 1
        if step % 2 == 0:
            energies.append(sum(infos[a]["interval_energy"] for a in env.possible_agents))
    env.close()
    assert energies == [TABLE_1_ENERGY[name]] * 2


def test_unit_poses_are_the_cubes_centres_orientations_and_their_centre_of_mass():
    env = CreatureEnv(CreatureConfig(n_units=3, max_intervals=1))
    env.reset(seed=0)
    env.step({a: np.array([1.0, 0.0, 0.0], np.float32) for a in env.agents})
    positions, quaternions, centre = env.unit_poses(refresh=True)
    np.testing.assert_array_equal(positions, env.unit_positions())
    np.testing.assert_allclose(np.linalg.norm(quaternions, axis=1), 1.0)
    np.testing.assert_allclose(centre, positions.mean(axis=0))  # three equal masses, nothing else moves
    env.close()


def test_truncation_after_max_intervals_never_termination():
    env = creature_v0.parallel_env(n_units=2, max_intervals=2)
    env.reset(seed=0)
    for step in range(4):
        _, _, terminations, truncations, _ = env.step(zero_actions(env))
        assert not any(terminations.values())
        assert all(truncations.values()) == (step == 3)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def perturbed_episodes(resets, reset_twice=False):
    """The perturbations seen over successive episodes, one ``reset(**kwargs)`` each."""
    env = creature_v0.parallel_env(n_units=3, max_intervals=3, perturbation_probability=0.5)
    episodes = []
    for kwargs in resets:
        env.reset(**kwargs)
        if reset_twice:
            env.reset()
        hits = []
        while env.agents:
            _, _, _, _, infos = env.step(zero_actions(env))
            hits += [(a, tuple(info["perturbation"])) for a, info in infos.items() if "perturbation" in info]
        episodes.append(hits)
    return episodes


def test_reset_without_seed_continues_the_seeded_stream():
    """Gymnasium's convention: reset(seed=0), reset() is the same sequence every time."""
    first = perturbed_episodes([{"seed": 0}, {}, {}])
    assert perturbed_episodes([{"seed": 0}, {}, {}]) == first
    assert first[1] != first[0] and first[2] != first[1]  # the stream goes on; it does not restart
    assert perturbed_episodes([{"seed": 0}], reset_twice=True) == perturbed_episodes([{"seed": 0}], reset_twice=True)


def test_reset_with_a_seed_after_some_steps_reseeds():
    episodes = perturbed_episodes([{"seed": 5}, {"seed": 5}, {"seed": 6}])
    assert episodes[0] == episodes[1] != episodes[2]


def test_perturbations_are_off_by_default_and_seeded_when_on():
    env = creature_v0.parallel_env(n_units=3, max_intervals=3)
    env.reset(seed=0)
    while env.agents:
        _, _, _, _, infos = env.step(zero_actions(env))
        assert not any("perturbation" in info for info in infos.values())
    env = creature_v0.parallel_env(n_units=3, max_intervals=3, perturbation_probability=1.0, perturbation_strength=2.0)
    env.reset(seed=0)
    _, _, _, _, infos = env.step(zero_actions(env))
    hit = [a for a, info in infos.items() if "perturbation" in info]
    assert len(hit) == 1
    assert np.linalg.norm(infos[hit[0]]["perturbation"]) == pytest.approx(2.0)


BAD_ACTIONS = [
    ({"unit_1": [np.nan, 0, 0]}, "unit_1.*not finite"),
    ({"unit_1": [np.inf, 0, 0]}, "unit_1.*not finite"),
    ({"unit_1": [0.1, 0.2]}, r"unit_1.*shape \(2,\)"),
    ({"unit_1": np.zeros((1, 3))}, r"unit_1.*shape \(1, 3\)"),
    ({"unit_1": ["a", "b", "c"]}, "unit_1.*real numbers"),
    ({"unit_1": ["1", "2", "3"]}, "unit_1.*real numbers"),  # numpy would parse the text
    ({"unit_1": np.array([1j, 0, 0])}, "unit_1.*real numbers.*complex"),  # a cast would drop 1j
    ({"unit_1": np.array([0.1, 0, 0], dtype=object)}, "unit_1.*real numbers.*object"),
    ({"unit_1": [0.1, [0], 0]}, "unit_1"),
    ({"unit_1": None}, "unit_1"),
    ({"unit_7": [0, 0, 0]}, "unknown agent 'unit_7'"),
]


@pytest.mark.parametrize("override,message", BAD_ACTIONS)
def test_bad_action_is_refused_before_anything_is_applied(override, message):
    env = creature_v0.parallel_env(n_units=3)
    env.reset(seed=0)
    env.step(zero_actions(env))
    qpos, time, ctrl = env.data.qpos.copy(), env.data.time, env.data.ctrl.copy()
    clock = env.clock
    actions = {**zero_actions(env), **override}
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    assert env.data.qpos.tobytes() == qpos.tobytes() and env.data.time == time
    assert env.data.ctrl.tobytes() == ctrl.tobytes() and env.clock == clock
    _, _, _, _, infos = env.step(zero_actions(env))  # the next valid step works
    assert infos["unit_0"]["phase"] == "N"


def test_huge_action_keeps_its_direction_instead_of_overflowing_to_zero():
    env = creature_v0.parallel_env(n_units=2)
    env.reset(seed=0)
    actions = {"unit_0": np.array([1e308, 1e308, 0.0]), "unit_1": np.array([-3e38, 0, 1e38], np.float32)}
    _, _, _, _, infos = env.step(actions)
    np.testing.assert_array_equal(infos["unit_0"]["applied_force"], [0.5, 0.5, 0.0])
    np.testing.assert_allclose(infos["unit_1"]["applied_force"], [-0.75, 0.0, 0.25], rtol=1e-6)
    assert infos["unit_0"]["energy"] == 1.0


def test_missing_live_agent_is_refused():
    env = creature_v0.parallel_env(n_units=3)
    env.reset(seed=0)
    actions = zero_actions(env)
    del actions["unit_2"]
    with pytest.raises(ValueError, match="unit_2"):
        env.step(actions)


@pytest.mark.parametrize("field,value", [
    ("n_units", 1), ("n_units", 101), ("n_units", 2.5), ("timestep", -0.01), ("friction", float("nan")),
    ("t_eval", 0.0123), ("max_intervals", 0), ("perturbation_probability", 1.5), ("arena_size", 5.0),
    ("reward", "flying"), ("reward", None),
])
def test_invalid_config_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        creature_v0.parallel_env(**{field: value})


def test_unknown_config_field_is_named():
    with pytest.raises(ConfigError, match="forse_scale"):
        creature_v0.parallel_env(forse_scale=3.0)


def test_physics_blow_up_truncates_with_an_info_and_no_nan():
    env = creature_v0.parallel_env(n_units=3, force_scale=1e12)
    observations, _ = env.reset(seed=0)
    before = observations["unit_0"].copy()
    observations, rewards, terminations, truncations, infos = env.step(
        {a: np.array([1, 0, 0], np.float32) for a in env.agents})
    assert all(truncations.values()) and not any(terminations.values())
    assert all("physics blow-up" in info["physics_error"] for info in infos.values())
    assert rewards == {a: 0.0 for a in infos}
    assert all(info["phase"] == "P" and info["interval"] == 0 for info in infos.values())
    assert all(np.all(np.isfinite(o)) for o in observations.values())
    np.testing.assert_array_equal(observations["unit_0"], before)  # the last finite observation
    assert env.agents == []


def test_non_finite_state_is_reported():
    env = creature_v0.parallel_env(n_units=2)
    env.reset(seed=0)
    env.data.qvel[0] = np.nan
    _, _, _, truncations, infos = env.step(zero_actions(env))
    assert all(truncations.values())
    assert "physics blow-up" in infos["unit_0"]["physics_error"]


def test_rgb_array_frame():
    env = creature_v0.parallel_env(n_units=3, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    assert frame.std() > 10  # not blank: floor, walls and cubes differ
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 50


def test_human_mode_without_display_warns_and_does_not_hang(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    env = creature_v0.parallel_env(n_units=2, render_mode="human")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.reset(seed=0)
        env.step(zero_actions(env))
        assert env.render() is None
    env.close()
    assert any("display" in str(w.message) for w in caught)


def test_bad_render_mode_is_refused():
    with pytest.raises(ValueError, match="render_mode"):
        creature_v0.parallel_env(render_mode="ascii")


def test_unknown_agent_space_is_refused():
    env = creature_v0.parallel_env(n_units=2)
    with pytest.raises(ValueError, match="unit_5"):
        env.action_space("unit_5")


def test_substep_hook_sees_the_inside_of_a_phase_and_changes_no_physics():
    def episode(hook_every):
        env = creature_v0.parallel_env(n_units=3, max_intervals=2, perturbation_probability=0.5)
        times = []
        if hook_every:
            def hook(time):
                mujoco.mj_kinematics(env.model, env.data)  # allowed: derived quantities only
                assert time == env.data.time == env.sim_time
                times.append(time)
            env.set_substep_hook(hook, hook_every)
        env.reset(seed=1)
        forces = pattern_actions("Type5", 3)
        for step in range(4):
            env.step({a: forces[i, step % 2] for i, a in enumerate(env.agents)})
        return env.data.qpos.copy(), times

    plain, _ = episode(0)
    hooked, times = episode(40)
    assert plain.tobytes() == hooked.tobytes()
    steps = CreatureConfig().steps_per_phase
    assert len(times) >= 4 * (steps // 40 - 1)  # a few calls inside every phase
    assert times == sorted(times) and times[0] < CreatureConfig().t_eval / 2


def test_substep_hook_every_must_be_positive():
    env = creature_v0.parallel_env(n_units=2)
    with pytest.raises(ValueError, match="every"):
        env.set_substep_hook(lambda time: None, 0)
