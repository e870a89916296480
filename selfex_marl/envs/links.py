"""How two neighbouring cubes are joined: the joint model, its bend limit, spring and damper.

The paper: each unit "is connected to its neighbouring unit(s) through a chain of
universal joints, thus giving them complete freedom to rotate along the X axis, while
rotations along the other axes are constrained by collisions with nearby units". Every
cube is a free body (maximal coordinates, ``creature_model``), so a joint is a set of
equality constraints between two free bodies, never a joint of a kinematic tree; the
mass matrix stays block-diagonal whatever the joint. Names, for the pair
``unit_{i-1}``/``unit_i`` (written ``A``/``B``, their chain axis X):

* ``unit_i`` (equality, every joint): a ``connect`` holding A's and B's points at the
  middle of the gap together: a **ball** joint, rotation free about every axis;
* ``unit_i_axis`` (equality, ``joint="twist"``): a second ``connect`` on the chain axis,
  half an edge towards A's centre. Two shared points on X leave only the rotation about
  the line through them: a **twist** hinge about X;
* ``unit_i_cross`` (tendon and equality, ``joint="universal"``): a straight tendon from
  the point ``r`` along A's X to the point ``r`` along B's second hinge axis ``h``, both
  from the shared mid-gap point, held at its length at rest (``r √2``). Its length is
  ``r √(2 - 2 X_A·h_B)``, so it keeps ``X_A ⊥ h_B``: the constraint of a Hooke joint
  whose first hinge is A's X and whose second is B's ``h``. The only rotation it stops is
  about the third axis, ``X_A × h_B``;
* ``unit_i_bend`` (tendon, ``bend_limit`` set): from ``r`` behind the mid-gap point on A's
  X to ``r`` ahead of it on B's X; its length is ``2 r cos(φ/2)`` for a bend φ between the
  two chain axes (twist does not change it), and a tendon limit keeps it above
  ``2 r cos(bend_limit/2)``;
* ``unit_i_a`` ... ``unit_i_d`` (tendons, ``joint_damping`` or ``joint_stiffness`` > 0): the
  spring-dampers, see :func:`add_spring_dampers`.

``r`` is a quarter edge for every tendon here.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.frames import PAPER_TO_MUJOCO

DAMPERS = ("a", "b", "c", "d")
"""Suffixes of the four spring-damper tendons of each pair of neighbours."""

LINK_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
"""``solimp`` of the joints' equality constraints: stiff from the first millimetre (``docs/physics.md``)."""
LINK_DAMPING_RATIO = 1.0
"""The joints' constraints are critically damped (:func:`link_solref`)."""


LINK_TIME_CONSTANT = 0.01
"""The joints' constraints' time constant (s), unless two time steps are longer."""


def link_solref(physics: CreatureConfig) -> list[float]:
    """``solref`` of the joints' constraints: time constant :data:`LINK_TIME_CONSTANT` (two
    steps at the default 0.005 s) or two time steps, whichever is longer (MuJoCo stiffens a
    shorter one silently), critically damped."""
    return [max(LINK_TIME_CONSTANT, 2 * physics.timestep), LINK_DAMPING_RATIO]


def add_link(spec: mujoco.MjSpec, physics: CreatureConfig, i: int) -> None:
    """Joins ``unit_{i-1}`` and ``unit_i`` as ``physics`` says (see the module doc)."""
    pitch, r = physics.cube_edge + physics.gap, physics.cube_edge / 4
    previous, current = f"unit_{i - 1}", f"unit_{i}"
    _connect(spec, physics, current, previous, current, [pitch / 2, 0.0, 0.0])
    if physics.joint == "twist":
        _connect(spec, physics, f"{current}_axis", previous, current, [pitch / 2 - physics.cube_edge / 2, 0.0, 0.0])
    elif physics.joint == "universal":
        hinge = PAPER_TO_MUJOCO[:, "XYZ".index(physics.universal_axis)]
        tendon = _straight_tendon(spec, f"{current}_cross", (previous, [pitch / 2 + r, 0.0, 0.0]),
                                  (current, (np.array([-pitch / 2, 0.0, 0.0]) + r * hinge).tolist()))
        spec.add_equality(
            name=f"{current}_cross", type=mujoco.mjtEq.mjEQ_TENDON, objtype=mujoco.mjtObj.mjOBJ_TENDON,
            name1=tendon.name, data=[0.0] * 12, solref=link_solref(physics), solimp=list(LINK_SOLIMP),
        )
    if physics.bend_limit is not None:
        tendon = _straight_tendon(spec, f"{current}_bend", (previous, [pitch / 2 - r, 0.0, 0.0]),
                                  (current, [-pitch / 2 + r, 0.0, 0.0]))
        tendon.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        tendon.range = [2 * r * math.cos(math.radians(physics.bend_limit) / 2), 4 * r]
        tendon.solref_limit = link_solref(physics)
        tendon.solimp_limit = list(LINK_SOLIMP)
    if physics.joint_damping > 0 or physics.joint_stiffness > 0:
        add_spring_dampers(spec, physics, i)


def _connect(spec: mujoco.MjSpec, physics: CreatureConfig, name: str, body1: str, body2: str,
             anchor: list[float]) -> None:
    """A ``connect`` equality holding ``anchor`` (in ``body1``'s frame) where it is on ``body2`` at rest."""
    spec.add_equality(
        name=name, type=mujoco.mjtEq.mjEQ_CONNECT, objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1=body1, name2=body2, data=anchor + [0.0] * 9,
        solref=link_solref(physics), solimp=list(LINK_SOLIMP),
    )


def _straight_tendon(spec: mujoco.MjSpec, name: str, start: tuple[str, list[float]],
                     end: tuple[str, list[float]]) -> mujoco.MjsTendon:
    """A spatial tendon straight between a point of one body and a point of another."""
    tendon = spec.add_tendon(name=name)
    for suffix, (body, pos) in (("from", start), ("to", end)):
        site = spec.body(body).add_site(name=f"{name}_{suffix}", pos=pos, group=5)
        tendon.wrap_site(site.name)
    return tendon


def add_spring_dampers(spec: mujoco.MjSpec, physics: CreatureConfig, i: int) -> None:
    """Joins ``unit_{i-1}`` and ``unit_i`` by four spring-damper tendons across the gap.

    The tendons run from points of one facing face to points of the other, offset
    ``r = a/4`` from the chain axis and crossed by a quarter turn (the point at angle θ
    on one face to the point at θ + 90° on the other), so that a bend about either
    transverse axis and a twist about the chain axis all change some tendon's length to
    first order. Each damps the rate of change of its length with ``joint_damping / r²``
    and pulls it back to its length at rest with ``joint_stiffness / r²``, which for a small
    relative rotation θ (rate ω) gives a torque of the order of ``joint_stiffness · θ +
    joint_damping · ω``: a spring back to the straight chain, and the damping a damped ball
    joint would have.
    """
    half, r = physics.cube_edge / 2, physics.cube_edge / 4
    previous, current = f"unit_{i - 1}", f"unit_{i}"
    angles = np.arange(4) * np.pi / 2
    for suffix, angle in zip(DAMPERS, angles):
        a = [half, r * np.cos(angle), r * np.sin(angle)]
        b = [-half, r * np.cos(angle + np.pi / 2), r * np.sin(angle + np.pi / 2)]
        site_a = spec.body(previous).add_site(name=f"{current}_{suffix}_from", pos=a, group=5)
        site_b = spec.body(current).add_site(name=f"{current}_{suffix}_to", pos=b, group=5)
        tendon = spec.add_tendon(name=f"{current}_{suffix}", damping=physics.joint_damping / r**2)
        if physics.joint_stiffness > 0:
            tendon.stiffness = [physics.joint_stiffness / r**2, 0.0, 0.0]  # springlength: the length at rest
        tendon.wrap_site(site_a.name)
        tendon.wrap_site(site_b.name)
