"""Builds the creature and its arena as a MuJoCo model with ``mujoco.MjSpec``.

Names (one scheme for MuJoCo and PettingZoo, nothing unnamed):

* body, geom, site and free joint ``unit_i``;
* equalities and tendons ``unit_i...`` (i >= 1): the joint joining ``unit_i`` to
  ``unit_{i-1}`` at the middle of the gap between them, its bend limit and spring-dampers
  (``envs/links.py`` names each);
* actuators ``unit_i_x``, ``unit_i_y``, ``unit_i_z``: forces along the paper's X, Y, Z
  axes of the cube's own frame, ``force_scale`` newtons per unit of control;
* geoms ``floor``, ``wall_east``, ``wall_west``, ``wall_north``, ``wall_south``.

Maximal coordinates: every cube is a free body of the world, and each pair of
neighbours is held by equality constraints (by default one ``connect``, a ball joint: the
two anchor points at mid-gap are kept together, rotation is free; ``joint`` picks another
model, ``envs/links.py``). The mass matrix is then block-diagonal
(6x6 per cube) and a step costs the same per cube at any length, where a nested chain of
ball joints gives a dense matrix factorised in cubic time (``docs/physics.md``).
Neighbours collide, so bending is limited by the cubes' faces meeting, as in the paper.

Friction: MuJoCo uses the larger of two geoms' friction unless one geom has a higher
``priority``; the floor and the walls have priority 1, so a cube on the floor slides
with ``floor_friction`` (lower or higher than ``friction``), and two cubes with
``friction``. The priority makes the floor's ``solref``/``solimp`` the contact's too, so
``floor_solref``/``floor_solimp`` shape a cube's contacts with the floor and walls, and
``cube_solref``/``cube_solimp`` those of two cubes.
"""

from __future__ import annotations

import mujoco
import numpy as np

from selfex_marl import config
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.frames import PAPER_TO_MUJOCO
from selfex_marl.envs.links import add_link

AXES = ("x", "y", "z")
"""The paper's axis labels, in the order of an action vector."""
WALLS = ("wall_east", "wall_west", "wall_north", "wall_south")
INTEGRATORS = {name: getattr(mujoco.mjtIntegrator, f"mjINT_{name.upper()}") for name in config.INTEGRATORS}
"""The config's integrator names, as MuJoCo's enum."""
CONES = {name: getattr(mujoco.mjtCone, f"mjCONE_{name.upper()}") for name in config.CONES}
"""The config's friction cones, as MuJoCo's enum."""


def unit_name(index: int) -> str:
    """Returns the name shared by a unit's body, geom, site, joint and agent id."""
    return f"unit_{index}"


def build_spec(physics: CreatureConfig) -> mujoco.MjSpec:
    """Returns an ``MjSpec`` of the arena and the chain described by ``physics``."""
    spec = mujoco.MjSpec()
    spec.modelname = f"selfex_creature_{physics.n_units}"
    spec.option.timestep = physics.timestep
    spec.option.viscosity = physics.viscosity
    spec.option.integrator = INTEGRATORS[physics.integrator]
    spec.option.cone = CONES[physics.cone]
    spec.option.impratio = physics.impratio
    spec.option.noslip_iterations = physics.noslip_iterations
    _add_arena(spec, physics)
    _add_chain(spec, physics)
    return spec


def build_model(physics: CreatureConfig) -> mujoco.MjModel:
    """Compiles the model described by ``physics``."""
    return build_spec(physics).compile()


def _friction(physics: CreatureConfig, sliding: float) -> list[float]:
    return [sliding, physics.torsional_friction, physics.rolling_friction]


FLOOR_RGBA = (0.85, 0.85, 0.8, 1.0)
FLOOR_SLAB = 0.005
"""Half thickness of the slab drawn for the floor plane (a recording, a Bullet frame)."""
WALL_RGBA = (0.8, 0.2, 0.2, 1.0)


def cube_rgba(index: int) -> tuple[float, float, float, float]:
    """A cube's colour: two blues, alternating along the chain."""
    return (0.2, 0.45, 0.8, 1.0) if index % 2 else (0.3, 0.6, 0.9, 1.0)


def floor_half_extent(physics: CreatureConfig) -> float:
    """Half the side of the floor as drawn (one edge past the walls' inner faces)."""
    return physics.arena_half + 1


def wall_boxes(physics: CreatureConfig) -> list[tuple[str, list[float], list[float]]]:
    """The four walls as ``(name, centre, half sizes)``, world frame."""
    half = physics.arena_half
    thickness = 0.5 * physics.cube_edge
    height = physics.wall_height / 2
    along = half + 2 * thickness
    return [
        ("wall_east", [half + thickness, 0, height], [thickness, along, height]),
        ("wall_west", [-half - thickness, 0, height], [thickness, along, height]),
        ("wall_north", [0, half + thickness, height], [along, thickness, height]),
        ("wall_south", [0, -half - thickness, height], [along, thickness, height]),
    ]


def chain_centres(physics: CreatureConfig) -> list[list[float]]:
    """Every cube's centre at the plain start: the chain straight along x, centred, on the floor."""
    edge, pitch = physics.cube_edge, physics.cube_edge + physics.gap
    start_x = -(physics.n_units - 1) * pitch / 2  # the chain is centred in the arena
    return [[start_x + i * pitch, 0.0, edge / 2] for i in range(physics.n_units)]


def _add_arena(spec: mujoco.MjSpec, physics: CreatureConfig) -> None:
    world = spec.worldbody
    half = floor_half_extent(physics)
    contact = {"friction": _friction(physics, physics.floor_friction), "priority": 1, "condim": physics.condim,
               "solref": list(physics.floor_solref), "solimp": list(physics.floor_solimp)}
    world.add_light(name="sun", pos=[0, 0, 30], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    world.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[half, half, 0.1],
        rgba=list(FLOOR_RGBA), **contact,
    )
    for name, pos, size in wall_boxes(physics):
        world.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size,
            rgba=list(WALL_RGBA), **contact,
        )


def _add_chain(spec: mujoco.MjSpec, physics: CreatureConfig) -> None:
    edge = physics.cube_edge
    for i, centre in enumerate(chain_centres(physics)):
        name = unit_name(i)
        body = spec.worldbody.add_body(name=name, pos=centre)
        body.add_freejoint(name=name)
        body.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[edge / 2] * 3,
            mass=physics.cube_mass, friction=_friction(physics, physics.friction), condim=physics.condim,
            solref=list(physics.cube_solref), solimp=list(physics.cube_solimp),
            rgba=list(cube_rgba(i)),
        )
        body.add_site(name=name, size=[edge / 10] * 3)
        for axis_index, axis in enumerate(AXES):
            gear = np.zeros(6)
            gear[:3] = physics.force_scale * PAPER_TO_MUJOCO[:, axis_index]  # paper axis in the site frame
            spec.add_actuator(
                name=f"{name}_{axis}", trntype=mujoco.mjtTrn.mjTRN_SITE, target=name,
                gear=gear.tolist(), ctrllimited=True, ctrlrange=[-1.0, 1.0],
            )
        if i:
            add_link(spec, physics, i)
