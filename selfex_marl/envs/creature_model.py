"""Builds the creature and its arena as a MuJoCo model with ``mujoco.MjSpec``.

Names (one scheme for MuJoCo and PettingZoo, nothing unnamed):

* body, geom, site ``unit_i``; joint ``unit_i`` (the free joint of ``unit_0``, the ball
  joint attaching ``unit_i`` to ``unit_{i-1}`` otherwise);
* actuators ``unit_i_x``, ``unit_i_y``, ``unit_i_z``: forces along the paper's X, Y, Z
  axes of the cube's own frame, ``force_scale`` newtons per unit of control;
* geoms ``floor``, ``wall_east``, ``wall_west``, ``wall_north``, ``wall_south``.

Each ``unit_i`` body is the child of ``unit_{i-1}``, so the chain is one kinematic tree;
the ball joint sits in the middle of the gap. MuJoCo ignores parent-child contacts by
default; we disable that filter so that neighbouring cubes collide and limit bending.
"""

from __future__ import annotations

import mujoco
import numpy as np

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.frames import PAPER_TO_MUJOCO

AXES = ("x", "y", "z")
"""The paper's axis labels, in the order of an action vector."""
WALLS = ("wall_east", "wall_west", "wall_north", "wall_south")


def unit_name(index: int) -> str:
    """Returns the name shared by a unit's body, geom, site, joint and agent id."""
    return f"unit_{index}"


def build_spec(config: CreatureConfig) -> mujoco.MjSpec:
    """Returns an ``MjSpec`` of the arena and the chain described by ``config``."""
    spec = mujoco.MjSpec()
    spec.modelname = f"selfex_creature_{config.n_units}"
    spec.option.timestep = config.timestep
    spec.option.viscosity = config.viscosity
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_FILTERPARENT
    _add_arena(spec, config)
    _add_chain(spec, config)
    return spec


def build_model(config: CreatureConfig) -> mujoco.MjModel:
    """Compiles the model described by ``config``."""
    return build_spec(config).compile()


def _add_arena(spec: mujoco.MjSpec, config: CreatureConfig) -> None:
    world = spec.worldbody
    half = config.arena_size / 2
    friction = [config.friction, 0.005, 0.0001]
    world.add_light(name="sun", pos=[0, 0, 30], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    world.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[half + 1, half + 1, 0.1],
        friction=friction, rgba=[0.85, 0.85, 0.8, 1],
    )
    thickness = 0.5 * config.cube_edge
    height = config.wall_height / 2
    along = half + 2 * thickness
    for name, pos, size in (
        ("wall_east", [half + thickness, 0, height], [thickness, along, height]),
        ("wall_west", [-half - thickness, 0, height], [thickness, along, height]),
        ("wall_north", [0, half + thickness, height], [along, thickness, height]),
        ("wall_south", [0, -half - thickness, height], [along, thickness, height]),
    ):
        world.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size,
            friction=friction, rgba=[0.8, 0.2, 0.2, 1],
        )


def _add_chain(spec: mujoco.MjSpec, config: CreatureConfig) -> None:
    edge, pitch = config.cube_edge, config.cube_edge + config.gap
    start_x = -(config.n_units - 1) * pitch / 2  # the chain is centred in the arena
    parent = spec.worldbody
    for i in range(config.n_units):
        name = unit_name(i)
        pos = [start_x, 0.0, edge / 2] if i == 0 else [pitch, 0.0, 0.0]
        body = parent.add_body(name=name, pos=pos)
        if i == 0:
            body.add_freejoint(name=name)
        else:
            body.add_joint(
                name=name, type=mujoco.mjtJoint.mjJNT_BALL, pos=[-pitch / 2, 0, 0],
                damping=config.joint_damping,
            )
        body.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[edge / 2] * 3,
            mass=config.cube_mass, friction=[config.friction, 0.005, 0.0001],
            rgba=[0.2, 0.45, 0.8, 1] if i % 2 else [0.3, 0.6, 0.9, 1],
        )
        body.add_site(name=name, size=[edge / 10] * 3)
        for axis_index, axis in enumerate(AXES):
            gear = np.zeros(6)
            gear[:3] = config.force_scale * PAPER_TO_MUJOCO[:, axis_index]  # paper axis in the site frame
            spec.add_actuator(
                name=f"{name}_{axis}", trntype=mujoco.mjtTrn.mjTRN_SITE, target=name,
                gear=gear.tolist(), ctrllimited=True, ctrlrange=[-1.0, 1.0],
            )
        parent = body
