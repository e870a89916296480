"""The creature in PyBullet (``engine="bullet"``): the same environment, checked as MuJoCo's
is, and physics that does what each piece of the model says."""

from __future__ import annotations

import builtins
import math

import numpy as np
import pytest

from selfex_marl.config import MUJOCO_FIELDS, ConfigError, CreatureConfig
from selfex_marl.envs import creature_v0
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.envs.engines import EngineMissing, make_engine
from selfex_marl.envs.starts import PLAIN_START, StartCondition
from selfex_marl.patterns import pattern_actions
from tests.envs.test_env_options import pettingzoo_suites

pytest.importorskip("pybullet", reason="engine='bullet' needs the bullet extra (scripts/test installs it)")

BULLET = dict(engine="bullet")


def _episode(config: CreatureConfig, pattern: str, steps: int, seed: int = 0):
    env = CreatureEnv(config)
    env.reset(seed=seed)
    forces = pattern_actions(pattern, config.n_units)
    out = []
    for k in range(steps):
        observations, _, _, _, infos = env.step({a: forces[i, k % 2] for i, a in enumerate(env.agents)})
        assert "physics_error" not in infos["unit_0"]
        out.append(np.stack(list(observations.values())))
    env.close()
    return np.stack(out)


def _bend_angles(quaternions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pair of neighbours: the angle between their chain axes (bend) and the relative turn (deg)."""
    w, x, y, z = quaternions.T
    axis = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=1)  # each cube's x
    bend = np.degrees(np.arccos(np.clip(np.sum(axis[1:] * axis[:-1], axis=1), -1, 1)))
    turn = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(quaternions[1:] * quaternions[:-1], axis=1)), 0, 1)))
    return bend, turn


def test_pettingzoo_suites_pass_on_bullet():
    pettingzoo_suites(**BULLET)


def test_same_seed_same_episode_bit_for_bit_and_a_reset_forgets_the_last():
    config = CreatureConfig(n_units=4, max_intervals=3, reset_noise_scale=1.0, perturbation_probability=0.5, **BULLET)
    first, again = _episode(config, "Type5", 6, seed=3), _episode(config, "Type5", 6, seed=3)
    assert first.tobytes() == again.tobytes()
    env = CreatureEnv(config)
    forces = pattern_actions("Type5", 4)
    runs = []
    for _ in range(2):  # two episodes in one env: the world is rebuilt at each reset
        env.reset(seed=3)
        runs.append([env.step({a: forces[i, k % 2] for i, a in enumerate(env.agents)})[0]["unit_2"] for k in range(6)])
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(np.stack(runs[0]), first[:, 2])


def test_the_layout_is_mujocos_and_the_plain_start_is_the_same_pose():
    bullet, mujoco = CreatureEnv(CreatureConfig(n_units=3, **BULLET)), CreatureEnv(CreatureConfig(n_units=3))
    (b, _), (m, _) = bullet.reset(seed=0), mujoco.reset(seed=0)
    assert bullet.observation_spaces == mujoco.observation_spaces and bullet.action_spaces == mujoco.action_spaces
    for agent in b:
        np.testing.assert_allclose(b[agent], m[agent], atol=1e-9)  # at rest, straight, same place
    assert bullet.sim_time == 0.0


def test_a_jittered_start_is_the_same_pose_in_both_engines():
    start = StartCondition(yaw=0.1, shift=(0.3, -0.2), cube_yaws=(0.01, -0.005, 0.0))
    poses = []
    for engine in ("mujoco", "bullet"):
        env = CreatureEnv(CreatureConfig(n_units=3, engine=engine))
        env.reset(options={"start": start})
        poses.append(env.unit_poses())
    for a, b in zip(*poses):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_twist_joint_keeps_the_bend_near_zero_and_a_ball_joint_bends_to_the_faces():
    # Type1 arches the chain: every pair bends (about the paper's Z) under its forces
    ball = _episode(CreatureConfig(n_units=4, **BULLET), "Type1", 4)
    twist = _episode(CreatureConfig(n_units=4, joint="twist", **BULLET), "Type1", 4)
    ball_bend, _ = _bend_angles(ball[-1][:, :4])
    twist_bend, _ = _bend_angles(twist[-1][:, :4])
    assert twist_bend.max() < 1.0
    assert 5.0 < ball_bend.max() < 26.0  # the faces meet near 23° (the paper's gap)


def test_joint_stiffness_returns_a_bent_chain_to_straight():
    def final_bend(stiffness: float) -> float:
        # bent 15° on a nearly frictionless floor (MuJoCo's gives 14.4° and 0.6°)
        env = CreatureEnv(CreatureConfig(n_units=2, joint_stiffness=stiffness, floor_friction=0.02, **BULLET))
        env.reset(options={"start": StartCondition(cube_yaws=(0.0, math.radians(15)))})
        zero = {a: np.zeros(3) for a in env.agents}
        for _ in range(4):
            env.step(zero)
        return float(_bend_angles(env.unit_poses()[1])[0][0])

    assert final_bend(0.0) > 10.0  # nothing brings it back (damping only slows it)
    assert final_bend(30.0) < 3.0


def test_a_cube_sticks_below_the_floors_friction_and_slides_above_it():
    def slide(push_over_weight: float) -> float:
        physics = CreatureConfig(n_units=2, floor_friction=0.5, friction=1.0, viscosity=0.0, joint_damping=0.0,
                                 force_scale=push_over_weight * 0.5 * 2 * 9.81 / 2, **BULLET)
        env = CreatureEnv(physics)  # two cubes pushed along the chain: one body of 2 kg on the floor
        env.reset(seed=0)
        start = env.unit_positions()
        env.step({a: np.array([1.0, 0.0, 0.0]) for a in env.agents})
        return float(np.abs(env.unit_positions() - start)[:, 0].max())

    assert slide(0.8) < 1e-3  # hard Coulomb friction: no creep below μ m g
    # above it, the net force 0.2 μ m g over the phase's 1 s: 0.2 * 0.5 * 9.81 / 2 = 0.49 edges
    assert slide(1.2) == pytest.approx(0.49, rel=0.05)


def test_viscosity_is_mujocos_drag():
    """A cube thrown in the air slows as MuJoCo's Stokes drag says: F = -3π a μ v, τ = -π a³ μ ω."""
    def spin_down(engine: str) -> tuple[float, float]:
        physics = CreatureConfig(n_units=2, engine=engine, viscosity=0.5, joint_damping=0.0)
        engine_ = make_engine(physics)
        engine_.reset(PLAIN_START)
        before = engine_.kinematics().positions[:, 2].mean()
        engine_.run_phase(np.array([[0.0, 1.0, 0.0]] * 2), None, None, 1)  # lift: paper +Y is up
        after = engine_.kinematics()
        engine_.close()
        return float(after.positions[:, 2].mean() - before), float(after.linear[:, 2].mean())

    (mujoco_height, mujoco_speed), (bullet_height, bullet_speed) = spin_down("mujoco"), spin_down("bullet")
    assert bullet_height == pytest.approx(mujoco_height, rel=0.02)
    assert bullet_speed == pytest.approx(mujoco_speed, rel=0.02)


def test_the_walls_are_seen_as_contacts():
    env = CreatureEnv(CreatureConfig(n_units=2, arena_size=5.0, **BULLET))
    env.reset(seed=0)
    assert env.engine.wall_contacts() == (0, frozenset())
    push = {a: np.array([1.0, 0.0, 0.0]) for a in env.agents}  # along +x: unit_1 meets the east wall
    for _ in range(4):
        env.step(push)
    count, touching = env.engine.wall_contacts()
    assert count > 0 and (1, 0) in touching


def test_a_blow_up_is_reported_not_passed_on_as_nan():
    env = CreatureEnv(CreatureConfig(n_units=2, force_scale=1e12, viscosity=0.0, **BULLET))
    env.reset(seed=0)
    observations, rewards, _, truncations, infos = env.step({a: np.array([0.5, 0.5, 0.0]) for a in env.agents})
    assert "physics blow-up" in infos["unit_0"]["physics_error"]
    assert all(truncations.values()) and set(rewards.values()) == {0.0} and not env.agents
    assert all(np.all(np.isfinite(o)) for o in observations.values())


def test_rgb_frames_and_the_scene_come_from_bullet():
    env = creature_v0.parallel_env(n_units=3, render_mode="rgb_array", **BULLET)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 5
    names = [box.name for box in env.engine.scene()]
    assert names == ["floor", "wall_east", "wall_west", "wall_north", "wall_south", "unit_0", "unit_1", "unit_2"]
    assert [b.half_size for b in env.engine.scene()] == [b.half_size for b in CreatureEnv(CreatureConfig(n_units=3)).engine.scene()]


def test_human_rendering_needs_mujoco():
    with pytest.raises(ValueError, match="human.*mujoco"):
        CreatureEnv(CreatureConfig(**BULLET), render_mode="human")


def test_mujoco_has_model_and_data_and_bullet_says_where_to_look():
    env = CreatureEnv(CreatureConfig(n_units=2, **BULLET))
    with pytest.raises(AttributeError, match="env.engine"):
        env.model


@pytest.mark.parametrize("field, value", [
    ("scale_friction", 0.5), ("bend_limit", 10.0), ("floor_solref", (0.05, 1.0)), ("cone", "elliptic"),
    ("impratio", 2.0), ("noslip_iterations", 4), ("integrator", "Euler"),
])
def test_a_field_bullet_does_not_read_is_refused_naming_it(field, value):
    assert field in MUJOCO_FIELDS
    with pytest.raises(ConfigError, match=f"{field}=.*engine='bullet' does not read it"):
        CreatureConfig(**{field: value}, **BULLET)


@pytest.mark.parametrize("field", ["bullet_restitution", "bullet_linear_damping", "bullet_angular_damping"])
def test_a_bullet_field_is_refused_with_mujoco(field):
    with pytest.raises(ConfigError, match=f"{field}=.*engine='mujoco' does not read it"):
        CreatureConfig(**{field: 0.5})


@pytest.mark.parametrize("changes, match", [
    (dict(engine="jinngine"), "engine='jinngine' is invalid: must be one of"),
    (dict(engine="bullet", joint="universal"), "no universal joint"),
    (dict(engine="bullet", floor_friction=12.0), "clamps a contact's friction"),
    (dict(engine="bullet", friction=0.0), "multiplies two bodies' coefficients"),
    (dict(engine="bullet", bullet_solver_iterations=0), "bullet_solver_iterations=0"),
])
def test_bad_bullet_configs_are_refused(changes, match):
    with pytest.raises(ConfigError, match=match):
        CreatureConfig(**changes)


def test_a_missing_pybullet_names_the_extra(monkeypatch, capsys):
    import sys

    from selfex_marl.cli import main

    monkeypatch.delitem(sys.modules, "selfex_marl.envs.bullet_engine", raising=False)
    real_import = builtins.__import__

    def without_pybullet(name, *args, **kwargs):
        if name == "pybullet":
            raise ModuleNotFoundError("No module named 'pybullet'", name="pybullet")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", without_pybullet)
    with pytest.raises(EngineMissing, match=r"selfex-marl\[bullet\]"):
        CreatureEnv(CreatureConfig(**BULLET))
    assert main(["--physics", "engine=bullet", "baselines", "--intervals", "1"]) == 2
    assert "needs PyBullet: pip install 'selfex-marl[bullet]'" in capsys.readouterr().err


def test_bullet_longer_timestep_needs_no_mujoco_solref_rule():
    CreatureConfig(timestep=0.02, **BULLET)  # jinngine ran at tens of milliseconds
    with pytest.raises(ConfigError, match="floor_solref"):
        CreatureConfig(timestep=0.02)


def test_a_bullet_run_records_and_reads_back_as_it_ran(tmp_path):
    from selfex_marl.runtime import run_episode
    from selfex_marl.telemetry import RunRecorder, TelemetryConfig, open_recording

    physics = CreatureConfig(n_units=3, arena_size=6.0, **BULLET)
    with RunRecorder(tmp_path / "bullet.rrd", physics, controller="Type2", seed=0,
                     settings=TelemetryConfig(pose_rate=5.0)) as recorder:
        result = run_episode("Type2", CreatureConfig(n_units=3, arena_size=6.0, max_intervals=2, **BULLET), 0,
                             observers=[recorder])
    recording = open_recording(tmp_path / "bullet.rrd")
    np.testing.assert_allclose(recording.delta_s, np.array(result.metrics.unit_delta_s))


def test_the_decentralisation_kit_passes_on_bullet_in_process_and_over_tcp():
    from selfex_marl.testing import check_decentralised

    report = check_decentralised("Type4", n_units=3, intervals=2, jitter=0, physics=CreatureConfig(**BULLET))
    assert report.checks == ["references", "traffic", "round trip", "determinism", "tcp"]


@pytest.mark.parametrize("argv", [["calibrate", "--space", "family", "--trials", "1"], ["calibrate", "--map"]])
def test_the_mujoco_family_search_and_map_are_refused_on_bullet(argv, capsys, tmp_path):
    from selfex_marl.cli import main

    assert main(["--physics", "engine=bullet", *argv, "--storage", f"sqlite:///{tmp_path / 'x.db'}"]) == 2
    assert "--space constants (the default) searches that engine's own knobs" in capsys.readouterr().err


def test_calibrate_on_bullet_searches_bullets_own_knobs_and_names_the_engine(tmp_path, capsys):
    """``selfex --physics engine=bullet calibrate``: one trial over Bullet's search space, its report's
    provenance naming PyBullet, and the command that reproduces the best naming the engine."""
    import json

    from selfex_marl.cli import main
    from selfex_marl.experiments.calibration.constants import search_space

    report = tmp_path / "calibration.json"
    assert main(["--physics", "engine=bullet", "--physics", "n_units=3", "calibrate", "--trials", "1",
                 "--intervals", "2", "--conditions", "1", "--workers", "1",
                 "--storage", f"sqlite:///{tmp_path / 'study.db'}", "--json", str(report)]) == 0
    assert "--physics engine=bullet" in capsys.readouterr().out
    data = json.loads(report.read_text())
    searched = {r.name for r in search_space(CreatureConfig(engine="bullet"))}  # condim 3: no spin or roll
    assert set(data["params"]) == searched and {"bullet_restitution", "timestep", "force_scale"} <= searched
    assert data["settings"]["config"]["engine"] == "bullet" and "pybullet" in data["provenance"]


def test_an_ensemble_on_bullet_is_filed_and_shown_under_pybullets_version(tmp_path, capsys):
    """``selfex --physics engine=bullet ensemble``: its members under ``pybullet-VERSION/``, its table's
    version column "engine" naming PyBullet (a MuJoCo ensemble keeps ``mujoco-VERSION/`` and "MuJoCo")."""
    import json

    from selfex_marl.cli import main
    from selfex_marl.provenance import versions

    version = versions("bullet")["pybullet"]
    out = tmp_path / "ensemble"
    assert main(["--physics", "engine=bullet", "--physics", "n_units=3", "ensemble", "--out", str(out), "--runs", "1",
                 "--intervals", "2", "--members", "defaults", "--workers", "1",
                 "--cache-dir", str(tmp_path / "cache")]) == 0
    assert (out / f"pybullet-{version}" / "defaults" / "member.json").is_file()
    assert not list(out.glob("mujoco-*"))
    assert "| physics | engine |" in (out / "ensemble.md").read_text()
    (member,) = json.loads((out / "ensemble.json").read_text())["members"]
    assert member["mujoco"] == f"pybullet {version}"
