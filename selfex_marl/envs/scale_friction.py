"""Scale-like friction: extra floor friction across the chain, none along it.

The paper says its patterns imitate the locomotion of snakes and worms, whose scales
and setae grip the ground more across the body than along it. MuJoCo's contact
friction is the same in every tangent direction for a box on a plane, so this adds the
difference as a force: while a cube touches the floor, a Coulomb-like force opposes the
component of its velocity across the chain (the horizontal direction perpendicular to
the cube's own x axis, the chain's axis at rest), of magnitude at most
``coefficient · m g``:

    F = -coefficient · m g · tanh(v_across / v_slip) · across

``v_slip`` (:data:`SLIP_SPEED`) smooths the sign so that an explicit force stays stable
at the time step (its slope ``coefficient · m g / v_slip`` times ``dt / m`` stays below
1 for coefficients up to 2); the price is a creep below the Coulomb bound, ``v_slip ·
artanh(F / bound)`` (a cube pushed at half the bound drifts at 0.05 m/s). The cube's weight stands in for its normal force: computing the contact
forces each step would cost more than the physics.
"""

from __future__ import annotations

import mujoco
import numpy as np

from selfex_marl.config import CreatureConfig

SLIP_SPEED = 0.1
"""Speed (m/s) over which the force rises from 0 to nearly its Coulomb bound."""


class ScaleFriction:
    """Computes the across-chain friction of every cube and writes it to ``xfrc_applied``.

    Args:
        model: the creature model.
        physics: its configuration (``scale_friction`` is the coefficient).
        body_ids: the cubes' body ids, in unit order.
    """

    def __init__(self, model: mujoco.MjModel, physics: CreatureConfig, body_ids: np.ndarray) -> None:
        self._bodies = np.asarray(body_ids)
        self._bound = physics.scale_friction * physics.cube_mass * float(-model.opt.gravity[2])
        self._floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self._unit_of_geom = np.full(model.ngeom, -1)
        self._unit_of_geom[model.body_geomadr[self._bodies]] = np.arange(len(self._bodies))

    def step(self, model: mujoco.MjModel, data: mujoco.MjData, nstep: int) -> None:
        """Runs ``nstep`` physics steps, each with the force of its own start state.

        ``mj_step1`` computes the state's positions, contacts and velocities, the force is
        set from them, and ``mj_step2`` integrates: together they are one ``mj_step``.
        """
        for _ in range(nstep):
            mujoco.mj_step1(model, data)
            self.apply(data)
            mujoco.mj_step2(model, data)

    def apply(self, data: mujoco.MjData) -> None:
        """Sets the force part of ``xfrc_applied`` of every cube from the state ``data`` holds."""
        forces = np.zeros((len(self._bodies), 3))
        if data.ncon:
            geoms = data.contact.geom
            other = np.where(geoms[:, 0] == self._floor, geoms[:, 1], np.where(geoms[:, 1] == self._floor, geoms[:, 0], -1))
            touching = np.unique(self._unit_of_geom[other[other >= 0]])
            touching = touching[touching >= 0]
            if touching.size:
                bodies = self._bodies[touching]
                axis = data.xmat[bodies].reshape(-1, 3, 3)[:, :, 0]  # each cube's own x axis, world frame
                across = np.column_stack([-axis[:, 1], axis[:, 0], np.zeros(len(bodies))])
                norm = np.linalg.norm(across, axis=1)
                across = across / np.maximum(norm, 1e-9)[:, None]
                velocity = data.cvel[bodies, 3:]  # linear velocity at the cube's centre (a free body)
                speed = np.einsum("ij,ij->i", velocity, across)
                forces[touching] = -self._bound * np.tanh(speed / SLIP_SPEED)[:, None] * across
        data.xfrc_applied[self._bodies, :3] = forces
