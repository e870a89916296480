"""Cube-wall contacts read from MuJoCo's contact list."""

from __future__ import annotations

import mujoco

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.contacts import WallContacts
from selfex_marl.envs.creature_model import WALLS, build_model


def test_a_cube_resting_against_a_wall_is_found_and_the_floor_is_not():
    config = CreatureConfig(n_units=2)
    model = build_model(config)
    data = mujoco.MjData(model)
    contacts = WallContacts(model, config.n_units)
    mujoco.mj_forward(model, data)
    assert contacts.find(data) == (0, frozenset())  # on the floor, in the middle: no wall
    half = config.arena_half
    east_face = data.xpos[model.body("unit_1").id][0] + config.cube_edge / 2
    data.qpos[0::7] += half - east_face + 0.001  # every cube's free joint x: unit_1 presses the east wall
    mujoco.mj_forward(model, data)
    count, pairs = contacts.find(data)
    assert count >= 1 and pairs == {(1, WALLS.index("wall_east"))}
