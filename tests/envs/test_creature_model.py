"""The MjSpec-built model: counts, names, frames."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature_model import AXES, WALLS, build_model
from selfex_marl.envs.frames import (
    PAPER_TO_MUJOCO,
    ground_xz,
    mujoco_to_paper,
    paper_to_mujoco,
)


@pytest.mark.parametrize("n", [3, 10])
def test_exact_model_counts(n):
    model = build_model(CreatureConfig(n_units=n))
    assert model.nbody == n + 1  # world + one body per cube
    assert model.njnt == n  # one free joint, n-1 ball joints
    assert model.nu == 3 * n
    assert model.nsite == n
    assert model.ngeom == n + 5  # cubes, floor, four walls
    assert model.nq == 7 + 4 * (n - 1)
    assert model.nv == 6 + 3 * (n - 1)


def test_every_element_is_named():
    model = build_model(CreatureConfig(n_units=4))
    for obj, count in (
        (mujoco.mjtObj.mjOBJ_BODY, model.nbody), (mujoco.mjtObj.mjOBJ_JOINT, model.njnt),
        (mujoco.mjtObj.mjOBJ_GEOM, model.ngeom), (mujoco.mjtObj.mjOBJ_SITE, model.nsite),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu),
    ):
        names = [mujoco.mj_id2name(model, obj, i) for i in range(count)]
        start = 1 if obj == mujoco.mjtObj.mjOBJ_BODY else 0  # the world body
        assert all(names[start:]), (obj, names)
    assert [model.actuator(i).name for i in range(3)] == [f"unit_0_{a}" for a in AXES]
    for wall in WALLS + ("floor",):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, wall) >= 0
    assert model.joint("unit_0").type == mujoco.mjtJoint.mjJNT_FREE
    assert model.joint("unit_2").type == mujoco.mjtJoint.mjJNT_BALL


def test_ball_joint_sits_in_the_middle_of_the_gap():
    config = CreatureConfig()
    model = build_model(config)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    joint_x = data.xanchor[model.joint("unit_1").id][0]
    right_face_of_unit_0 = data.xpos[model.body("unit_0").id][0] + config.cube_edge / 2
    assert joint_x == pytest.approx(right_face_of_unit_0 + config.gap / 2)
    assert config.gap == pytest.approx(config.cube_edge / 5)


def test_neighbour_collisions_are_enabled():
    model = build_model(CreatureConfig())
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT


@pytest.mark.parametrize("n", [2, 100])
def test_extreme_lengths_build_and_step(n):
    model = build_model(CreatureConfig(n_units=n, arena_size=4 * n))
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
