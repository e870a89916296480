"""The creature in MuJoCo (``CreatureConfig.engine = "mujoco"``, the default): the model of
``creature_model.py`` stepped a phase at a time (``engine.py`` says what an engine does)."""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.contacts import WallContacts
from selfex_marl.envs.creature_model import FLOOR_SLAB, WALLS, build_model, unit_name
from selfex_marl.envs.engine import Engine, Kinematics, SceneBox, SubstepHook
from selfex_marl.envs.rendering import FrameRenderer, HumanViewer
from selfex_marl.envs.scale_friction import ScaleFriction
from selfex_marl.envs.starts import StartCondition

_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC,
)
CHUNK_STEPS = 100
"""Most physics steps per call into MuJoCo (about 7 ms for 10 cubes): the signal latency."""


class MujocoEngine(Engine):
    """The creature as a MuJoCo model; :attr:`model` and :attr:`data` are MuJoCo's own."""

    name = "mujoco"

    def __init__(self, physics: CreatureConfig) -> None:
        self.config = physics
        self.model = build_model(physics)
        self.data = mujoco.MjData(self.model)
        self.body_ids = np.array([
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, unit_name(i)) for i in range(physics.n_units)
        ])
        self._scale_friction = (
            ScaleFriction(self.model, physics, self.body_ids) if physics.scale_friction > 0 else None
        )
        self._wall_contacts = WallContacts(self.model, physics.n_units)
        self._frame_renderer: FrameRenderer | None = None
        self._viewer: HumanViewer | None = None

    def reset(self, start: StartCondition) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = start.qpos(self.model.qpos0, self.config.cube_edge)
        mujoco.mj_forward(self.model, self.data)

    @property
    def time(self) -> float:
        return float(self.data.time)

    def run_phase(self, forces: NDArray[np.float64], perturbation: tuple[int, NDArray[np.float64]] | None,
                  hook: SubstepHook | None, every: int) -> str | None:
        warnings_before, phase_start = self._instability_warnings(), self.data.time
        self.data.ctrl[:] = forces.ravel()  # the actuators' gear maps the paper's axes (creature_model)
        steps = self.config.steps_per_phase
        if perturbation is None:
            self._advance(steps, hook, every)
        else:
            unit, impulse = perturbation
            body = self.body_ids[unit]
            self.data.xfrc_applied[body, 3:] = impulse / self.config.timestep  # an angular impulse over one step
            self._advance(1, None, steps)
            self.data.xfrc_applied[body, 3:] = 0.0
            self._advance(steps - 1, hook, every)
        return self._physics_error(warnings_before, phase_start)

    def _advance(self, steps: int, hook: SubstepHook | None, every: int) -> None:
        """Runs ``steps`` physics steps, calling ``hook`` every ``every`` of them.

        MuJoCo runs at most :data:`CHUNK_STEPS` steps per call, so that Python handles
        a signal (Ctrl-C, a SIGTERM handler) within a chunk's time even in a long phase.
        ``mj_step(nstep=k)`` is ``k`` single steps: chunking changes nothing, bit for bit.
        """
        every = every if hook is not None else steps
        done = 0
        while done < steps:
            chunk = min(CHUNK_STEPS, every - done % every, steps - done)
            if self._scale_friction is None:  # the one place the physics advances
                mujoco.mj_step(self.model, self.data, nstep=chunk)
            else:
                self._scale_friction.step(self.model, self.data, chunk)
            done += chunk
            if hook is not None and done % every == 0 and done < steps:
                hook(float(self.data.time))  # the phase's end is the step's own observation

    def _instability_warnings(self) -> int:
        """Counts MuJoCo's warnings that it reset an unstable simulation."""
        return sum(self.data.warning[w].number for w in _INSTABILITY_WARNINGS)

    def _physics_error(self, warnings_before: int, phase_start: float) -> str | None:
        where = f"in the phase starting at t={phase_start:.3f} s"
        if self._instability_warnings() > warnings_before:
            return f"physics blow-up: MuJoCo warned of a bad position, velocity or acceleration {where}"
        if not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel))):
            return f"physics blow-up: non-finite state {where}"
        return None

    def kinematics(self) -> Kinematics:
        mujoco.mj_forward(self.model, self.data)  # mj_step leaves xpos/cvel one step behind qpos
        ids = self.body_ids
        angular = self.data.cvel[ids, :3]
        offset = self.data.xpos[ids] - self.data.subtree_com[self.model.body_rootid[ids]]
        linear = self.data.cvel[ids, 3:] + np.cross(angular, offset)
        return Kinematics(self.data.xpos[ids].copy(), self.data.xquat[ids].copy(), linear, angular.copy())

    def poses(self, *, refresh: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        if refresh:
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_comPos(self.model, self.data)
        ids = self.body_ids
        # the world's subtree holds every cube (free bodies of the world), the only massive bodies
        return self.data.xpos[ids].copy(), self.data.xquat[ids].copy(), self.data.subtree_com[0].copy()

    def wall_contacts(self) -> tuple[int, frozenset[tuple[int, int]]]:
        return self._wall_contacts.find(self.data)

    def scene(self) -> list[SceneBox]:
        """Read from the compiled model, so it is what MuJoCo simulates."""
        model, boxes = self.model, []
        for name in ("floor", *WALLS, *(unit_name(i) for i in range(self.config.n_units))):
            geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
            half, centre = model.geom_size[geom].copy(), model.geom_pos[geom].copy()
            if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_PLANE:
                # a plane's size is its half extent in x and y (size[2] is grid spacing): a thin slab below z = 0
                half[2] = FLOOR_SLAB
                below = np.zeros(3)
                mujoco.mju_rotVecQuat(below, np.array([0.0, 0.0, -half[2]]), model.geom_quat[geom])
                centre = centre + below
            boxes.append(SceneBox(name, tuple(half.tolist()), tuple(centre.tolist()),
                                  tuple(model.geom_quat[geom].tolist()), tuple(model.geom_rgba[geom].tolist())))
        return boxes

    def render(self) -> NDArray[np.uint8]:
        if self._frame_renderer is None:
            self._frame_renderer = FrameRenderer(self.model)
        return self._frame_renderer.render(self.data)

    def render_human(self, fps: float) -> None:
        if self._viewer is None:
            self._viewer = HumanViewer(self.model, self.data, fps)
        self._viewer.sync()

    def close(self) -> None:
        if self._frame_renderer is not None:
            self._frame_renderer.close()
            self._frame_renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
