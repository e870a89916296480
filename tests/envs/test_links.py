"""The joint models, the bend limit and the spring: each restricts what it says, measured on the model."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.envs.creature_model import build_model
from selfex_marl.patterns import PATTERN_NAMES, pattern_actions


def relative_rotation(model, data):
    """The rotation vector (degrees, MuJoCo axes of ``unit_0``) taking ``unit_0``'s frame to ``unit_1``'s."""
    a, b = (data.xmat[model.body(f"unit_{i}").id].reshape(3, 3) for i in (0, 1))
    quaternion, vector = np.empty(4), np.empty(3)
    mujoco.mju_mat2Quat(quaternion, (a.T @ b).ravel())
    mujoco.mju_quat2Vel(vector, quaternion, 1.0)
    return np.degrees(vector)


def twist_and_bend(torque, steps=400, release_after=None, **fields):
    """Two cubes in the air without gravity, a world torque on ``unit_1``: the last relative
    rotation and the largest magnitude of each component seen."""
    model = build_model(CreatureConfig(n_units=2, viscosity=0.0, joint_damping=0.5, **fields))
    model.opt.gravity[:] = 0.0
    data = mujoco.MjData(model)
    data.qpos[2::7] += 2.0
    body, largest = model.body("unit_1").id, np.zeros(3)
    for step in range(steps):
        pushing = release_after is None or step < release_after
        data.xfrc_applied[body, 3:] = torque if pushing else 0.0
        mujoco.mj_step(model, data)
        largest = np.maximum(largest, np.abs(relative_rotation(model, data)))
    return relative_rotation(model, data), largest


TWIST, PITCH, YAW = [2.0, 0, 0], [0, 2.0, 0], [0, 0, 2.0]  # about MuJoCo x (the chain), y (across), z (up)


def test_ball_joint_twists_freely_and_the_faces_stop_the_bend():
    assert abs(twist_and_bend(TWIST)[0][0]) > 90
    for torque, axis in ((PITCH, 1), (YAW, 2)):
        bend = abs(twist_and_bend(torque)[0][axis])
        assert 18 < bend < 26  # the faces meet near atan(gap / half edge) ≈ 22°


def test_twist_joint_keeps_both_bends_near_zero():
    assert abs(twist_and_bend(TWIST, joint="twist")[0][0]) > 90
    for torque in (PITCH, YAW):
        _, largest = twist_and_bend(torque, joint="twist")
        assert largest[1] < 1.0 and largest[2] < 1.0


@pytest.mark.parametrize("axis, free, locked", [("Z", PITCH, YAW), ("Y", YAW, PITCH)])
def test_universal_joint_keeps_its_third_rotation_near_zero(axis, free, locked):
    """Paper Z is MuJoCo -y (the chain arches), paper Y is MuJoCo z (it bends on the ground)."""
    free_axis, locked_axis = (1, 2) if axis == "Z" else (2, 1)
    assert abs(twist_and_bend(TWIST, joint="universal", universal_axis=axis)[0][0]) > 90
    assert abs(twist_and_bend(free, joint="universal", universal_axis=axis)[0][free_axis]) > 18
    _, largest = twist_and_bend(locked, joint="universal", universal_axis=axis)
    assert largest[locked_axis] < 1.0


@pytest.mark.parametrize("limit", [8.0, 15.0])
def test_bend_limit_holds_the_bend_near_its_angle(limit):
    for torque in (PITCH, YAW, [0, 0.5, 0]):
        bend = np.hypot(*twist_and_bend(torque, bend_limit=limit)[0][1:])
        assert limit - 2.5 < bend < limit + 2.0  # soft limits: within two degrees of the angle


def released_from_a_bend(degrees=15.0, steps=1000, **fields):
    """Two cubes in the air without gravity, ``unit_1`` turned about the vertical through the
    joint and let go at rest: the bend (degrees) after ``steps``."""
    model = build_model(CreatureConfig(n_units=2, viscosity=0.0, joint_damping=0.5, **fields))
    model.opt.gravity[:] = 0.0
    data = mujoco.MjData(model)
    angle = np.radians(degrees)
    cubes = data.qpos.reshape(2, 7)
    cubes[:, 2] += 2.0
    cubes[1, :2] = 0.6 * np.cos(angle), 0.6 * np.sin(angle)  # the joint is at the origin
    cubes[1, 3:] = np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return relative_rotation(model, data)[2]


def test_stiffness_returns_a_bent_chain_to_straight():
    assert released_from_a_bend() == pytest.approx(15.0, abs=0.5)  # no spring: nothing pulls it back
    assert abs(released_from_a_bend(joint_stiffness=5.0)) < 0.5
    bent, _ = twist_and_bend([0, 0, 0.3], joint_stiffness=5.0)
    assert 3 < bent[2] < 8  # 0.3 N m against 5 N m/rad: a few degrees, not the faces' 22


def sliding(noslip_iterations, force_scale=6.0, steps=4):
    """How far (edges) one cube, pushed along the floor below its friction limit, creeps."""
    env = CreatureEnv(CreatureConfig(n_units=2, force_scale=force_scale, noslip_iterations=noslip_iterations,
                                     viscosity=0.0, floor_solref=(0.06, 1.0)))
    env.reset(seed=0)
    start = env.unit_positions()
    for _ in range(steps):
        env.step({a: np.array([1.0, 0, 0], np.float32) for a in env.agents})
    return float(np.linalg.norm(env.unit_positions() - start, axis=1).mean())


def test_noslip_makes_a_pushed_cube_stick_below_its_friction_limit():
    """6 N against μ m g = 1.28 · 9.81 N: soft contacts creep, noslip stops the creep."""
    creep, stuck = sliding(0), sliding(10)
    assert creep > 5 * stuck and stuck < 0.005  # what is left is the cubes settling into the floor


@pytest.mark.parametrize("fields", [
    {"joint": "twist"}, {"joint": "universal"}, {"joint": "universal", "universal_axis": "Y"},
    {"bend_limit": 12.0, "joint_stiffness": 3.0}, {"condim": 6, "cone": "elliptic", "impratio": 5.0},
    {"noslip_iterations": 5, "integrator": "Euler"}, {"timestep": 0.02, "floor_solref": (0.04, 1.0),
                                                      "cube_solref": (0.04, 1.0)},
])
def test_every_pattern_runs_on_every_option(fields):
    """Each option plays every pattern for an interval without a blow-up, anchors held."""
    env = CreatureEnv(CreatureConfig(max_intervals=1, **fields))
    model = env.model
    for name in PATTERN_NAMES:
        env.reset(seed=0)
        forces = pattern_actions(name, env.config.n_units)
        for phase in (0, 1):
            *_, infos = env.step({agent: forces[i, phase] for i, agent in enumerate(env.agents)})
            assert not any("physics_error" in info for info in infos.values()), (name, fields)
        assert np.all(np.isfinite(env.data.qpos))
    assert model.neq >= env.config.n_units - 1


def test_the_default_model_has_only_the_ball_joints():
    model = build_model(CreatureConfig(n_units=3))
    assert [model.equality(i).name for i in range(model.neq)] == ["unit_1", "unit_2"]
    twist = build_model(CreatureConfig(n_units=3, joint="twist"))
    assert [twist.equality(i).name for i in range(twist.neq)] == ["unit_1", "unit_1_axis", "unit_2", "unit_2_axis"]
    universal = build_model(CreatureConfig(n_units=3, joint="universal", bend_limit=10.0))
    assert {universal.tendon(i).name for i in range(universal.ntendon)} >= {"unit_1_cross", "unit_1_bend"}
