"""The physics family's fields: defaults that change nothing, and bad values named."""

from __future__ import annotations

import json
from dataclasses import asdict

import mujoco
import numpy as np
import pytest

from selfex_marl.config import MUJOCO_SOLIMP, MUJOCO_SOLREF, ConfigError, CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.envs.creature_model import build_model


@pytest.mark.parametrize("fields, named", [
    ({"joint": "hinge"}, "joint"),
    ({"universal_axis": "X"}, "universal_axis"),
    ({"joint_stiffness": -1.0}, "joint_stiffness"),
    ({"bend_limit": 0.0}, "bend_limit"),
    ({"bend_limit": 200.0}, "bend_limit"),
    ({"bend_limit": 10.0, "joint": "twist"}, "bend_limit"),
    ({"floor_solref": (0.005, 1.0)}, "floor_solref"),  # shorter than two time steps
    ({"cube_solref": (0.02, 0.0)}, "cube_solref"),
    ({"cube_solref": (0.02,)}, "cube_solref"),
    ({"floor_solimp": (0.99, 0.9, 0.001, 0.5, 2.0)}, "floor_solimp"),  # dmin > dmax
    ({"cube_solimp": (0.9, 1.0, 0.001, 0.5, 2.0)}, "cube_solimp"),
    ({"floor_solref": "soft"}, "floor_solref"),
    ({"floor_solref": (float("nan"), 1.0)}, "floor_solref"),
    ({"condim": 2}, "condim"),
    ({"condim": True}, "condim"),
    ({"cone": "round"}, "cone"),
    ({"impratio": 0.0}, "impratio"),
    ({"noslip_iterations": -1}, "noslip_iterations"),
    ({"integrator": "verlet"}, "integrator"),
    ({"torsional_friction": -0.1}, "torsional_friction"),
])
def test_bad_values_are_refused_naming_the_field(fields, named):
    with pytest.raises(ConfigError, match=named):
        CreatureConfig(**fields)


def test_vectors_from_json_or_the_command_line_are_the_same_config():
    config = CreatureConfig(floor_solref=(0.04, 0.5))
    assert CreatureConfig(floor_solref=[0.04, 0.5]) == config
    assert CreatureConfig(floor_solref="0.04,0.5") == config
    assert CreatureConfig(**json.loads(json.dumps(asdict(config)))) == config


def test_defaults_are_mujocos_and_todays_model():
    config = CreatureConfig()
    assert (config.joint, config.bend_limit, config.joint_stiffness) == ("ball", None, 0.0)
    assert config.floor_solref == config.cube_solref == MUJOCO_SOLREF
    assert config.floor_solimp == config.cube_solimp == MUJOCO_SOLIMP
    model = build_model(config)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and model.opt.noslip_iterations == 0
    assert list(model.geom("floor").solref) == list(MUJOCO_SOLREF) and model.geom("unit_0").condim == 3


def test_each_field_reaches_the_model():
    model = build_model(CreatureConfig(
        floor_solref=(0.04, 0.7), cube_solimp=(0.8, 0.99, 0.002, 0.4, 3.0), condim=6, cone="elliptic",
        impratio=4.0, noslip_iterations=7, integrator="RK4", torsional_friction=0.01, rolling_friction=0.002))
    assert list(model.geom("floor").solref) == pytest.approx([0.04, 0.7])
    assert list(model.geom("wall_east").solref) == pytest.approx([0.04, 0.7])
    assert list(model.geom("unit_3").solimp) == pytest.approx([0.8, 0.99, 0.002, 0.4, 3.0])
    assert model.geom("floor").condim == model.geom("unit_0").condim == 6
    assert list(model.geom("unit_0").friction[1:]) == pytest.approx([0.01, 0.002])
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and model.opt.impratio == 4.0
    assert model.opt.noslip_iterations == 7 and model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4


def test_a_blow_up_is_reported_not_passed_on_as_nan():
    """Forces far beyond what the cubes and links can hold, an explicit step: the env says so."""
    env = CreatureEnv(CreatureConfig(force_scale=1e9, integrator="Euler", viscosity=0.0, joint_damping=0.0,
                                     max_intervals=5))
    env.reset(seed=0)
    while env.agents:
        observations, rewards, terminations, truncations, infos = env.step(
            {agent: env.action_space(agent).high for agent in env.agents})
    assert all("physics_error" in info for info in infos.values())
    assert all(np.isfinite(o).all() for o in observations.values()) and set(rewards.values()) == {0.0}
