"""The MjSpec-built model: counts, names, frames."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.envs.creature_model import AXES, WALLS, build_model
from selfex_marl.envs.frames import (
    PAPER_TO_MUJOCO,
    ground_xz,
    mujoco_to_paper,
    paper_to_mujoco,
)
from selfex_marl.patterns import PATTERN_NAMES, pattern_actions


@pytest.mark.parametrize("n", [3, 10])
def test_exact_model_counts(n):
    model = build_model(CreatureConfig(n_units=n))
    assert model.nbody == n + 1  # world + one free body per cube
    assert model.njnt == n  # one free joint per cube
    assert all(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
    assert model.neq == n - 1  # one connect per pair of neighbours
    assert all(model.eq_type == mujoco.mjtEq.mjEQ_CONNECT)
    assert model.ntendon == 4 * (n - 1)  # the dampers
    assert model.nu == 3 * n
    assert model.nsite == n + 8 * (n - 1)  # one per cube, two per damper
    assert model.ngeom == n + 5  # cubes, floor, four walls
    assert model.nq == 7 * n
    assert model.nv == 6 * n


def test_no_dampers_without_joint_damping():
    model = build_model(CreatureConfig(n_units=3, joint_damping=0.0))
    assert model.ntendon == 0 and model.nsite == 3


def test_every_element_is_named():
    model = build_model(CreatureConfig(n_units=4))
    for obj, count in (
        (mujoco.mjtObj.mjOBJ_BODY, model.nbody), (mujoco.mjtObj.mjOBJ_JOINT, model.njnt),
        (mujoco.mjtObj.mjOBJ_GEOM, model.ngeom), (mujoco.mjtObj.mjOBJ_SITE, model.nsite),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu), (mujoco.mjtObj.mjOBJ_EQUALITY, model.neq),
        (mujoco.mjtObj.mjOBJ_TENDON, model.ntendon),
    ):
        names = [mujoco.mj_id2name(model, obj, i) for i in range(count)]
        start = 1 if obj == mujoco.mjtObj.mjOBJ_BODY else 0  # the world body
        assert all(names[start:]), (obj, names)
    assert [model.actuator(i).name for i in range(3)] == [f"unit_0_{a}" for a in AXES]
    for wall in WALLS + ("floor",):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, wall) >= 0
    assert [model.equality(i).name for i in range(model.neq)] == ["unit_1", "unit_2", "unit_3"]
    assert model.body("unit_2").jntnum[0] == 1 and model.joint("unit_2").type == mujoco.mjtJoint.mjJNT_FREE


def anchors(model, data):
    """World positions (neq, 2, 3) of the two anchors of every connect constraint."""
    out = np.empty((model.neq, 2, 3))
    for side, bodies, local in ((0, model.eq_obj1id, model.eq_data[:, :3]), (1, model.eq_obj2id, model.eq_data[:, 3:6])):
        out[:, side] = data.xpos[bodies] + np.einsum("nij,nj->ni", data.xmat[bodies].reshape(-1, 3, 3), local)
    return out


def test_each_pair_is_joined_in_the_middle_of_the_gap():
    config = CreatureConfig()
    model = build_model(config)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    points = anchors(model, data)
    np.testing.assert_allclose(points[:, 0], points[:, 1], atol=1e-12)  # at rest the anchors coincide
    right_faces = data.xpos[[model.body(f"unit_{i}").id for i in range(config.n_units - 1)], 0] + config.cube_edge / 2
    np.testing.assert_allclose(points[:, 0, 0], right_faces + config.gap / 2, atol=1e-12)
    np.testing.assert_allclose(points[:, 0, 1:], [[0.0, config.cube_edge / 2]] * (config.n_units - 1))
    assert config.gap == pytest.approx(config.cube_edge / 5)


def test_neighbours_collide():
    """Two neighbours bent towards each other meet: their faces, not the joint, stop the bend."""
    config = CreatureConfig(n_units=2)
    model = build_model(config)
    data = mujoco.MjData(model)
    cubes = data.qpos.reshape(2, 7)
    cubes[1, 0] -= 0.25  # closer than the gap allows: the cubes overlap
    mujoco.mj_forward(model, data)
    pairs = {frozenset((int(a), int(b))) for a, b in data.contact.geom}
    assert frozenset((model.geom("unit_0").id, model.geom("unit_1").id)) in pairs


def test_floor_friction_below_the_cube_friction_is_the_one_used():
    """The floor's priority makes its friction the contact's, even when it is the smaller one."""
    config = CreatureConfig(n_units=2, friction=1.2, floor_friction=0.3)
    model = build_model(config)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    floor = model.geom("floor").id
    on_floor = [data.contact.friction[k, 0] for k in range(data.ncon) if floor in data.contact.geom[k]]
    assert on_floor and all(f == pytest.approx(0.3) for f in on_floor)
    assert model.geom("floor").priority > model.geom("unit_0").priority


def test_floor_friction_changes_how_far_a_pushed_chain_slides():
    def slide(floor_friction):
        env = CreatureEnv(CreatureConfig(n_units=2, friction=1.0, floor_friction=floor_friction, force_scale=8.0))
        env.reset(seed=0)
        start = env.unit_positions()
        env.step({a: np.array([1.0, 0, 0], np.float32) for a in env.agents})
        return float(np.linalg.norm(env.unit_positions() - start, axis=1).mean())

    assert slide(1.0) < 0.05  # 8 N cannot overcome μ m g = 9.8 N (soft contacts creep a little)
    assert slide(0.3) > 0.2  # but slides far on a slippery floor, though the cubes' own friction is 1


def max_anchor_gap(env, actions_of_step, steps):
    """Runs ``steps`` env steps; returns the largest anchor gap seen at any physics step."""
    worst = [0.0]

    def hook(time):
        mujoco.mj_kinematics(env.model, env.data)
        points = anchors(env.model, env.data)
        worst[0] = max(worst[0], float(np.linalg.norm(points[:, 0] - points[:, 1], axis=1).max()))

    env.set_substep_hook(hook, every=5)
    env.reset(seed=0)
    for k in range(steps):
        _, _, _, truncations, infos = env.step(actions_of_step(k))
        assert "physics_error" not in next(iter(infos.values()))
    return worst[0]


@pytest.mark.parametrize("name", PATTERN_NAMES)
def test_anchors_stay_within_one_percent_of_the_edge_under_each_pattern(name):
    config = CreatureConfig(max_intervals=10)
    env = CreatureEnv(config)
    forces = pattern_actions(name, config.n_units)
    gap = max_anchor_gap(env, lambda k: {a: forces[i, k % 2] for i, a in enumerate(env.possible_agents)}, 20)
    assert gap < 0.01 * config.cube_edge


def test_anchors_stay_within_one_percent_of_the_edge_under_full_force_random_actions():
    config = CreatureConfig(max_intervals=10)
    env = CreatureEnv(config)
    rng = np.random.default_rng(7)

    def actions(_):
        raw = rng.uniform(-1, 1, (config.n_units, 3))
        full = raw / np.abs(raw).sum(axis=1, keepdims=True)  # L1 norm 1: the largest force allowed
        return {a: full[i] for i, a in enumerate(env.possible_agents)}

    assert max_anchor_gap(env, actions, 20) < 0.01 * config.cube_edge


@pytest.mark.parametrize("n", [2, 100])
def test_extreme_lengths_build_and_step(n):
    model = build_model(CreatureConfig(n_units=n))
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=20)
    assert np.all(np.isfinite(data.qpos))


def test_axis_mapping_is_a_right_handed_rotation():
    assert np.linalg.det(PAPER_TO_MUJOCO) == pytest.approx(1.0)
    np.testing.assert_array_equal(paper_to_mujoco([0, 1, 0]), [0, 0, 1])  # paper Y is up
    np.testing.assert_array_equal(paper_to_mujoco([0, 0, 1]), [0, -1, 0])
    v = np.array([0.3, -1.2, 2.5])
    np.testing.assert_allclose(mujoco_to_paper(paper_to_mujoco(v)), v)
    np.testing.assert_allclose(ground_xz([[1.0, 2.0, 3.0]]), [[1.0, -2.0]])
