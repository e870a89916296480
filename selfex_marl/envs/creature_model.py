"""Builds the creature and its arena as a MuJoCo model with ``mujoco.MjSpec``.

Names (one scheme for MuJoCo and PettingZoo, nothing unnamed):

* body, geom, site and free joint ``unit_i``;
* equality ``unit_i`` (i >= 1): the ``connect`` constraint joining ``unit_i`` to
  ``unit_{i-1}`` at the middle of the gap between them;
* tendons ``unit_i_a`` ... ``unit_i_d`` (i >= 1, only when ``joint_damping > 0``): the
  dampers between ``unit_{i-1}`` and ``unit_i`` (see :func:`_add_dampers`);
* actuators ``unit_i_x``, ``unit_i_y``, ``unit_i_z``: forces along the paper's X, Y, Z
  axes of the cube's own frame, ``force_scale`` newtons per unit of control;
* geoms ``floor``, ``wall_east``, ``wall_west``, ``wall_north``, ``wall_south``.

Maximal coordinates: every cube is a free body of the world, and each pair of
neighbours is held by one ``connect`` equality (a ball joint: the two anchor points at
mid-gap are kept together, rotation is free). The mass matrix is then block-diagonal
(6x6 per cube) and a step costs the same per cube at any length, where a nested chain of
ball joints gives a dense matrix factorised in cubic time (``docs/physics.md``).
Neighbours collide, so bending is limited by the cubes' faces meeting, as in the paper.

Friction: MuJoCo uses the larger of two geoms' friction unless one geom has a higher
``priority``; the floor and the walls have priority 1, so a cube on the floor slides
with ``floor_friction`` (lower or higher than ``friction``), and two cubes with
``friction``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.frames import PAPER_TO_MUJOCO

AXES = ("x", "y", "z")
"""The paper's axis labels, in the order of an action vector."""
WALLS = ("wall_east", "wall_west", "wall_north", "wall_south")
DAMPERS = ("a", "b", "c", "d")
"""Suffixes of the four damper tendons of each pair of neighbours."""

LINK_SOLREF = (0.01, 1.0)
"""``solref`` of the connect constraints: time constant 2 time steps, critically damped."""
LINK_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
"""``solimp`` of the connect constraints: stiff from the first millimetre (``docs/physics.md``)."""


def unit_name(index: int) -> str:
    """Returns the name shared by a unit's body, geom, site, joint and agent id."""
    return f"unit_{index}"


def build_spec(physics: CreatureConfig) -> mujoco.MjSpec:
    """Returns an ``MjSpec`` of the arena and the chain described by ``physics``."""
    spec = mujoco.MjSpec()
    spec.modelname = f"selfex_creature_{physics.n_units}"
    spec.option.timestep = physics.timestep
    spec.option.viscosity = physics.viscosity
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    _add_arena(spec, physics)
    _add_chain(spec, physics)
    return spec


def build_model(physics: CreatureConfig) -> mujoco.MjModel:
    """Compiles the model described by ``physics``."""
    return build_spec(physics).compile()


def _friction(value: float) -> list[float]:
    return [value, 0.005, 0.0001]


def _add_arena(spec: mujoco.MjSpec, physics: CreatureConfig) -> None:
    world = spec.worldbody
    half = physics.arena_half
    friction = _friction(physics.floor_friction)
    world.add_light(name="sun", pos=[0, 0, 30], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    world.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[half + 1, half + 1, 0.1],
        friction=friction, priority=1, rgba=[0.85, 0.85, 0.8, 1],
    )
    thickness = 0.5 * physics.cube_edge
    height = physics.wall_height / 2
    along = half + 2 * thickness
    for name, pos, size in (
        ("wall_east", [half + thickness, 0, height], [thickness, along, height]),
        ("wall_west", [-half - thickness, 0, height], [thickness, along, height]),
        ("wall_north", [0, half + thickness, height], [along, thickness, height]),
        ("wall_south", [0, -half - thickness, height], [along, thickness, height]),
    ):
        world.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size,
            friction=friction, priority=1, rgba=[0.8, 0.2, 0.2, 1],
        )


def _add_chain(spec: mujoco.MjSpec, physics: CreatureConfig) -> None:
    edge, pitch = physics.cube_edge, physics.cube_edge + physics.gap
    start_x = -(physics.n_units - 1) * pitch / 2  # the chain is centred in the arena
    for i in range(physics.n_units):
        name = unit_name(i)
        body = spec.worldbody.add_body(name=name, pos=[start_x + i * pitch, 0.0, edge / 2])
        body.add_freejoint(name=name)
        body.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[edge / 2] * 3,
            mass=physics.cube_mass, friction=_friction(physics.friction),
            rgba=[0.2, 0.45, 0.8, 1] if i % 2 else [0.3, 0.6, 0.9, 1],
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
            spec.add_equality(
                name=name, type=mujoco.mjtEq.mjEQ_CONNECT, objtype=mujoco.mjtObj.mjOBJ_BODY,
                name1=unit_name(i - 1), name2=name, data=[pitch / 2, 0, 0] + [0.0] * 9,
                solref=list(LINK_SOLREF), solimp=list(LINK_SOLIMP),
            )
            if physics.joint_damping > 0:
                _add_dampers(spec, physics, i)


def _add_dampers(spec: mujoco.MjSpec, physics: CreatureConfig, i: int) -> None:
    """Joins ``unit_{i-1}`` and ``unit_i`` by four damped spatial tendons across the gap.

    The tendons run from points of one facing face to points of the other, offset
    ``r = a/4`` from the chain axis and crossed by a quarter turn (the point at angle θ
    on one face to the point at θ + 90° on the other), so that a bend about either
    transverse axis and a twist about the chain axis all change some tendon's length to
    first order. Each damps the rate of change of its length with ``joint_damping / r²``,
    which for a small relative rotation rate ω gives a damping torque of the order of
    ``joint_damping · ω``, as the ball joint's damping did. No stiffness: at rest they
    exert nothing.
    """
    half, r = physics.cube_edge / 2, physics.cube_edge / 4
    previous, current = unit_name(i - 1), unit_name(i)
    angles = np.arange(4) * np.pi / 2
    for k, (suffix, angle) in enumerate(zip(DAMPERS, angles)):
        a = [half, r * np.cos(angle), r * np.sin(angle)]
        b = [-half, r * np.cos(angle + np.pi / 2), r * np.sin(angle + np.pi / 2)]
        site_a = spec.body(previous).add_site(name=f"{current}_{suffix}_from", pos=a, group=5)
        site_b = spec.body(current).add_site(name=f"{current}_{suffix}_to", pos=b, group=5)
        tendon = spec.add_tendon(name=f"{current}_{suffix}", damping=physics.joint_damping / r**2)
        tendon.wrap_site(site_a.name)
        tendon.wrap_site(site_b.name)
