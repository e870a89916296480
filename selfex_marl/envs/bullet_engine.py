"""The creature in PyBullet (``CreatureConfig.engine = "bullet"``; the ``bullet`` extra).

Bullet is the family of the paper's engine, jinngine: rigid bodies with hard contacts,
Coulomb friction and constraints solved by sequential impulses (projected Gauss-Seidel)
at the velocity level, where MuJoCo solves soft contacts as a convex optimisation. The
creature is the same as MuJoCo's (``creature_model.py``), piece by piece:

* every cube a free rigid body (``useMaximalCoordinates``: Bullet's ``btRigidBody``, as
  MuJoCo's free bodies) of edge ``a`` and mass ``cube_mass``, the gap ``a/5``; the
  floor a plane and the four walls boxes, as MuJoCo's;
* the joint at mid-gap a point-to-point constraint (``"ball"``), plus a second one on the
  chain axis half an edge towards the previous cube's centre (``"twist"``: two shared
  points leave only the rotation about the line through them, as ``links.py`` builds
  it); Bullet's Python API has no universal joint, so ``"universal"`` is refused;
* neighbours collide (a constraint does not turn their collisions off: the faces limit
  the bend, near 23° for the paper's gap, as in MuJoCo);
* friction: Bullet multiplies two bodies' coefficients, so each cube has
  ``sqrt(friction)`` and the floor and walls ``floor_friction / sqrt(friction)``: a
  cube slides on the floor with ``floor_friction`` and on a cube with ``friction``, as
  MuJoCo's priority gives. With ``condim`` 4 and 6 the floor contact's spinning and
  rolling friction are ``torsional_friction`` and ``rolling_friction`` (the cubes carry
  them; Bullet combines them as ``s_cube · f_floor``); ``condim`` 1 is frictionless;
* the forces this module applies every step, as MuJoCo's passive and actuator forces:
  each cube's drive in its own frame at its centre of mass (``force_scale`` N per
  unit); the medium's drag with MuJoCo's formula for ``viscosity`` (``-3π a μ v`` and
  ``-π a³ μ ω``, MuJoCo's Stokes drag of a body whose equivalent box is the cube); and
  the four spring-damper tendons of ``links.add_spring_dampers`` between each pair of
  neighbours (``joint_damping``, ``joint_stiffness``), a force along each tendon of
  ``-(k (L - L0) + c dL/dt)``. MuJoCo integrates the damping implicitly
  (``implicitfast``), Bullet's step is explicit;
* Bullet's own linear and angular damping (0.04 by default) are off unless
  ``bullet_linear_damping``/``bullet_angular_damping`` say otherwise; no sleeping.

Every reset rebuilds the world (``resetSimulation``), so no contact cache or warm start
carries over from one episode to the next: the same start and forces give the same
trajectory, bit for bit, on one machine.
"""

from __future__ import annotations

import ctypes
import math
import os
import sys

import numpy as np
from numpy.typing import NDArray

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature_model import (
    FLOOR_RGBA, FLOOR_SLAB, WALL_RGBA, chain_centres, cube_rgba, floor_half_extent, unit_name, wall_boxes,
)
from selfex_marl.envs.engine import Engine, Kinematics, SceneBox, SubstepHook
from selfex_marl.envs.frames import PAPER_TO_MUJOCO
from selfex_marl.envs.links import DAMPERS
from selfex_marl.envs.rendering import camera_eye, chain_camera_distance
from selfex_marl.envs.starts import StartCondition



def _import_quietly():
    """Imports PyBullet without the build-time line its C code prints to stdout on import
    (it would mix into a command's output, e.g. ``--json -``)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            try:
                import pybullet
            finally:
                ctypes.CDLL(None).fflush(None)  # C's stdio buffer, written while stdout is /dev/null
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return pybullet


pybullet = _import_quietly()

GRAVITY = (0.0, 0.0, -9.81)
"""MuJoCo's default gravity, z up."""
SPEED_LIMIT = 1e4
"""A cube faster than this (m/s or rad/s) is a blow-up: Bullet has no instability warning."""
FIELD_OF_VIEW = 45.0
"""The frames' vertical field of view (degrees): MuJoCo's free camera's."""


class BulletEngine(Engine):
    """The creature in a PyBullet world of its own (a ``DIRECT`` client, no window)."""

    name = "bullet"

    def __init__(self, physics: CreatureConfig, frame_size: tuple[int, int] = (640, 480)) -> None:
        self.config = physics
        self._client = pybullet.connect(pybullet.DIRECT)
        self._frame_size = frame_size
        n, edge = physics.n_units, physics.cube_edge
        self._drive = physics.force_scale * PAPER_TO_MUJOCO  # paper axes -> the cube's frame, newtons
        self._linear_drag = 3 * math.pi * edge * physics.viscosity  # MuJoCo's Stokes drag, equivalent box = the cube
        self._angular_drag = math.pi * edge**3 * physics.viscosity
        self._tendons = _tendon_sites(physics) if physics.joint_damping > 0 or physics.joint_stiffness > 0 else None
        self._bodies: list[int] = []
        self._walls: dict[int, int] = {}
        self._steps = 0
        self._positions = np.zeros((n, 3))
        self._quaternions = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self._linear = np.zeros((n, 3))
        self._angular = np.zeros((n, 3))

    # -- building -----------------------------------------------------------------------

    def _call(self, function, *args, **kwargs):
        return function(*args, physicsClientId=self._client, **kwargs)

    def _build(self, start: StartCondition) -> None:
        cfg, call = self.config, self._call
        call(pybullet.resetSimulation)
        call(pybullet.setGravity, *GRAVITY)
        call(pybullet.setPhysicsEngineParameter, fixedTimeStep=cfg.timestep,
             numSolverIterations=cfg.bullet_solver_iterations, deterministicOverlappingPairs=1,
             enableConeFriction=0)  # two friction directions: a pyramid, as MuJoCo's default cone
        root = math.sqrt(cfg.friction) if cfg.friction > 0 else 0.0
        arena_friction = cfg.floor_friction / root if root else 0.0
        if cfg.condim == 1:
            root = arena_friction = 0.0
        floor_half = floor_half_extent(cfg)
        floor = call(pybullet.createMultiBody, 0, call(pybullet.createCollisionShape, pybullet.GEOM_PLANE),
                     call(pybullet.createVisualShape, pybullet.GEOM_BOX, halfExtents=[floor_half, floor_half, FLOOR_SLAB],
                          visualFramePosition=[0, 0, -FLOOR_SLAB], rgbaColor=list(FLOOR_RGBA)))
        self._set_contact(floor, arena_friction, 0.0, 0.0)
        self._walls = {}
        for index, (_, centre, half) in enumerate(wall_boxes(cfg)):
            wall = call(pybullet.createMultiBody, 0, call(pybullet.createCollisionShape, pybullet.GEOM_BOX, halfExtents=half),
                        call(pybullet.createVisualShape, pybullet.GEOM_BOX, halfExtents=half, rgbaColor=list(WALL_RGBA)),
                        basePosition=centre)
            self._set_contact(wall, arena_friction, 0.0, 0.0)
            self._walls[wall] = index
        spinning = cfg.torsional_friction / arena_friction if cfg.condim >= 4 and arena_friction else 0.0
        rolling = cfg.rolling_friction / arena_friction if cfg.condim == 6 and arena_friction else 0.0
        plain = np.array([[*centre, 1.0, 0.0, 0.0, 0.0] for centre in chain_centres(cfg)]).ravel()
        cubes = start.qpos(plain, cfg.cube_edge).reshape(-1, 7)
        box = call(pybullet.createCollisionShape, pybullet.GEOM_BOX, halfExtents=[cfg.cube_edge / 2] * 3)
        self._bodies = []
        for i, cube in enumerate(cubes):
            look = call(pybullet.createVisualShape, pybullet.GEOM_BOX, halfExtents=[cfg.cube_edge / 2] * 3,
                        rgbaColor=list(cube_rgba(i)))
            body = call(pybullet.createMultiBody, cfg.cube_mass, box, look, basePosition=cube[:3].tolist(),
                        baseOrientation=_xyzw(cube[3:]).tolist(), useMaximalCoordinates=True)
            self._set_contact(body, root, spinning, rolling)
            call(pybullet.changeDynamics, body, -1, linearDamping=cfg.bullet_linear_damping,
                 angularDamping=cfg.bullet_angular_damping, activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)
            self._bodies.append(body)
        self._join_neighbours()

    def _set_contact(self, body: int, lateral: float, spinning: float, rolling: float) -> None:
        self._call(pybullet.changeDynamics, body, -1, lateralFriction=lateral, spinningFriction=spinning,
                   rollingFriction=rolling, restitution=self.config.bullet_restitution)

    def _join_neighbours(self) -> None:
        """The joints of ``links.py`` that Bullet can express, as point-to-point constraints."""
        cfg = self.config
        pitch = cfg.cube_edge + cfg.gap
        anchors = [pitch / 2]  # the mid-gap point, in the previous cube's frame along x: a ball joint
        if cfg.joint == "twist":
            anchors.append(pitch / 2 - cfg.cube_edge / 2)  # a second point on the chain axis: a hinge about X
        for previous, current in zip(self._bodies, self._bodies[1:]):
            for anchor in anchors:
                constraint = self._call(pybullet.createConstraint, previous, -1, current, -1, pybullet.JOINT_POINT2POINT,
                                        [0, 0, 0], [anchor, 0, 0], [anchor - pitch, 0, 0])
                self._call(pybullet.changeConstraint, constraint, maxForce=1e12)

    # -- the Engine interface ---------------------------------------------------------

    def reset(self, start: StartCondition) -> None:
        self._build(start)
        self._steps = 0
        self._read_state()
        self._linear[:] = 0.0
        self._angular[:] = 0.0

    @property
    def time(self) -> float:
        return self._steps * self.config.timestep

    def run_phase(self, forces: NDArray[np.float64], perturbation: tuple[int, NDArray[np.float64]] | None,
                  hook: SubstepHook | None, every: int) -> str | None:
        phase_start = self.time
        drive = forces @ self._drive.T  # each cube's force in its own frame (n, 3)
        steps = self.config.steps_per_phase
        for step in range(steps):
            kick = perturbation if step == 0 else None
            self._step(drive, kick)
            error = self._physics_error(phase_start)
            if error is not None:
                return error
            if hook is not None and (step + 1) % every == 0 and step + 1 < steps:
                hook(self.time)
        return None

    def _step(self, drive: NDArray[np.float64], kick: tuple[int, NDArray[np.float64]] | None) -> None:
        """One physics step: this module's forces from the state at its start, then Bullet's step."""
        rotations = _rotations(self._quaternions)
        force = (rotations @ drive[:, :, None])[:, :, 0] - self._linear_drag * self._linear
        torque = -self._angular_drag * self._angular
        if self._tendons is not None:
            tendon_force, tendon_torque = self._tendon_forces(rotations)
            force += tendon_force
            torque += tendon_torque
        if kick is not None:
            unit, impulse = kick
            torque[unit] += impulse / self.config.timestep  # an angular impulse over one step
        for body, f, t, centre in zip(self._bodies, force.tolist(), torque.tolist(), self._positions.tolist()):
            self._call(pybullet.applyExternalForce, body, -1, f, centre, pybullet.WORLD_FRAME)
            self._call(pybullet.applyExternalTorque, body, -1, t, pybullet.WORLD_FRAME)
        self._call(pybullet.stepSimulation)
        self._steps += 1
        self._read_state()

    def _tendon_forces(self, rotations: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The spring-damper tendons' forces and torques about each cube's centre, (n, 3) each.

        Both ends of every tendon at once: index 0 the previous cube's end, 1 the current's.
        """
        sites, rest, stiffness, damping = self._tendons
        pair = (slice(0, -1), slice(1, None))
        arms = np.stack([rotations[cubes] @ sites[end].T for end, cubes in enumerate(pair)]).transpose(0, 1, 3, 2)
        centres = np.stack([self._positions[cubes] for cubes in pair])[:, :, None, :]
        spins = np.stack([self._angular[cubes] for cubes in pair])[:, :, None, :]
        speeds = np.stack([self._linear[cubes] for cubes in pair])[:, :, None, :]
        points = centres + arms  # (2, pairs, tendons, 3), world frame
        velocities = speeds + _cross(np.broadcast_to(spins, arms.shape), arms)
        span = points[1] - points[0]
        length = np.sqrt(np.sum(span * span, axis=2, keepdims=True))
        direction = span / np.maximum(length, 1e-12)
        rate = np.sum(direction * (velocities[1] - velocities[0]), axis=2, keepdims=True)
        pull = -(stiffness * (length - rest) + damping * rate) * direction  # on the current cube's end
        pulls = np.stack([-pull, pull])
        moments = _cross(arms, pulls).sum(axis=2)
        totals = pulls.sum(axis=2)
        force, torque = np.zeros((len(self._bodies), 3)), np.zeros((len(self._bodies), 3))
        for end, cubes in enumerate(pair):
            force[cubes] += totals[end]
            torque[cubes] += moments[end]
        return force, torque

    def _read_state(self) -> None:
        for i, body in enumerate(self._bodies):
            position, orientation = self._call(pybullet.getBasePositionAndOrientation, body)
            linear, angular = self._call(pybullet.getBaseVelocity, body)
            self._positions[i] = position
            self._quaternions[i] = orientation[3], orientation[0], orientation[1], orientation[2]
            self._linear[i] = linear
            self._angular[i] = angular

    def _physics_error(self, phase_start: float) -> str | None:
        state = (self._positions, self._quaternions, self._linear, self._angular)
        where = f"in the phase starting at t={phase_start:.3f} s"
        if not all(np.all(np.isfinite(part)) for part in state):
            return f"physics blow-up: non-finite state {where}"
        if max(np.abs(self._linear).max(), np.abs(self._angular).max()) > SPEED_LIMIT:
            return f"physics blow-up: Bullet gave a cube a speed above {SPEED_LIMIT:g} {where}"
        return None

    def kinematics(self) -> Kinematics:
        return Kinematics(self._positions.copy(), self._quaternions.copy(), self._linear.copy(), self._angular.copy())

    def poses(self, *, refresh: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        centre = self._positions.mean(axis=0)  # equal masses: the creature's centre of mass
        return self._positions.copy(), self._quaternions.copy(), centre

    def wall_contacts(self) -> tuple[int, frozenset[tuple[int, int]]]:
        count, pairs = 0, set()
        for unit, body in enumerate(self._bodies):
            for point in self._call(pybullet.getContactPoints, bodyA=body):
                wall = self._walls.get(point[2])
                if wall is not None:
                    count += 1
                    pairs.add((unit, wall))
        return count, frozenset(pairs)

    def scene(self) -> list[SceneBox]:
        cfg, identity = self.config, (1.0, 0.0, 0.0, 0.0)
        floor_half = floor_half_extent(cfg)
        boxes = [SceneBox("floor", (floor_half, floor_half, FLOOR_SLAB), (0.0, 0.0, -FLOOR_SLAB), identity, FLOOR_RGBA)]
        for name, centre, half in wall_boxes(cfg):
            boxes.append(SceneBox(name, tuple(map(float, half)), tuple(map(float, centre)), identity, WALL_RGBA))
        half = (cfg.cube_edge / 2,) * 3
        boxes += [SceneBox(unit_name(i), half, (0.0, 0.0, 0.0), identity, cube_rgba(i)) for i in range(cfg.n_units)]
        return boxes

    def render(self) -> NDArray[np.uint8]:
        width, height = self._frame_size
        target = self._positions.mean(axis=0)
        eye = camera_eye(target, chain_camera_distance(self.config.n_units))
        view = self._call(pybullet.computeViewMatrix, eye.tolist(), target.tolist(), [0, 0, 1])
        projection = self._call(pybullet.computeProjectionMatrixFOV, FIELD_OF_VIEW, width / height, 0.05, 500.0)
        image = self._call(pybullet.getCameraImage, width, height, view, projection, renderer=pybullet.ER_TINY_RENDERER)
        return np.asarray(image[2], dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

    def close(self) -> None:
        if self._client is not None and pybullet.isConnected(self._client):
            pybullet.disconnect(self._client)
        self._client = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - at interpreter shutdown pybullet may be gone
            pass


def _xyzw(quaternion: NDArray[np.float64]) -> NDArray[np.float64]:
    """MuJoCo's ``(w, x, y, z)`` as Bullet's ``(x, y, z, w)``."""
    return np.asarray(quaternion)[[1, 2, 3, 0]]


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a × b`` over the last axis (``np.cross`` costs more than the step here)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _rotations(quaternions: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices ``(n, 3, 3)`` of unit quaternions ``(n, 4; w, x, y, z)``."""
    w, x, y, z = quaternions.T
    out = np.empty((len(quaternions), 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return out


def _tendon_sites(physics: CreatureConfig):
    """The spring-damper tendons of ``links.add_spring_dampers``: their ends in each cube's
    frame (shape (2, 4, 3): on the previous cube, on the current), their length at rest,
    and their stiffness and damping (``joint_* / r²``)."""
    half, r = physics.cube_edge / 2, physics.cube_edge / 4
    angles = np.arange(len(DAMPERS)) * np.pi / 2
    on_previous = np.array([[half, r * np.cos(a), r * np.sin(a)] for a in angles])
    on_current = np.array([[-half, r * np.cos(a + np.pi / 2), r * np.sin(a + np.pi / 2)] for a in angles])
    pitch = physics.cube_edge + physics.gap
    rest = np.linalg.norm(on_current + [pitch, 0.0, 0.0] - on_previous, axis=1)[None, :, None]
    return np.stack([on_previous, on_current]), rest, physics.joint_stiffness / r**2, physics.joint_damping / r**2
