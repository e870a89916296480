"""The PettingZoo environment: API conformance, determinism, frames, failures."""

from __future__ import annotations

import warnings

import mujoco
import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
)

from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.envs import creature_v0
from selfex_marl.envs.creature import CLOCK_INDEX, OBS_SIZE, CreatureEnv
from selfex_marl.experiments.baselines import run_pattern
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


def test_env_adds_nothing_to_the_physics_of_a_bare_mujoco_loop():
    """Without perturbations the env's state equals a bare mj_step loop's, bit for bit."""
    config = CreatureConfig(n_units=4, max_intervals=3)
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


def test_reward_is_the_fitness_of_the_step():
    env = creature_v0.parallel_env(n_units=3)
    env.reset(seed=0)
    start = env.data.xpos[1:].copy()
    forces = pattern_actions("Type1", 3)
    _, rewards, _, _, infos = env.step({a: forces[i, 0] for i, a in enumerate(env.agents)})
    moved = np.linalg.norm(env.data.xpos[1:] - start, axis=1)
    for i, agent in enumerate(env.possible_agents):
        assert rewards[agent] == pytest.approx(moved[i] / (1 + infos[agent]["energy"]))  # eq. 1(b)


@pytest.mark.parametrize("name", PATTERN_NAMES)
def test_table_1_energies_per_interval(name):
    metrics = run_pattern(name, CreatureConfig(max_intervals=2))
    assert metrics.energy == [TABLE_1_ENERGY[name]] * 2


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
    ({"unit_1": ["a", "b", "c"]}, "unit_1.*cannot be cast"),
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
            def hook(data):
                mujoco.mj_kinematics(env.model, data)  # allowed: derived quantities only
                times.append(data.time)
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
        env.set_substep_hook(lambda data: None, 0)
