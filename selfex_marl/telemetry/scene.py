"""The static part of a recording: world axes, the arena and each cube's box."""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
import rerun as rr
from numpy.typing import NDArray

from selfex_marl.envs.creature_model import WALLS
from selfex_marl.telemetry import entities

_FLOOR = "floor"


def wxyz_to_xyzw(quaternions: NDArray[np.float64]) -> NDArray[np.float64]:
    """MuJoCo's (w, x, y, z) quaternions, last axis, as rerun's (x, y, z, w)."""
    return quaternions[..., [1, 2, 3, 0]]


def _rgba(model: mujoco.MjModel, geom: int) -> NDArray[np.uint8]:
    return np.round(np.clip(model.geom_rgba[geom], 0.0, 1.0) * 255).astype(np.uint8)


def _geom_id(model: mujoco.MjModel, name: str) -> int:
    geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    if geom < 0:
        raise ValueError(f"the model has no geom named {name!r}")
    return geom


def log_scene(recording: rr.RecordingStream, model: mujoco.MjModel, agents: Sequence[str]) -> None:
    """Logs, as static data, the world's axes, the floor, the walls and every cube's box.

    Geometry is read from the compiled model, so it is what MuJoCo simulates. A cube's
    box is logged in its body frame on :func:`entities.unit`, which its pose moves, and
    labelled with its index in the chain (``unit_3``'s box reads 3).
    """
    recording.log(entities.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # MuJoCo: right-handed, z up
    for name in (_FLOOR, *WALLS):
        geom = _geom_id(model, name)
        half = model.geom_size[geom].copy()
        centre = model.geom_pos[geom].copy()
        if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_PLANE:
            # a plane's size is its half extent in x and y (size[2] is grid spacing): a thin slab below z = 0
            half[2] = 0.005
            below = np.zeros(3)
            mujoco.mju_rotVecQuat(below, np.array([0.0, 0.0, -half[2]]), model.geom_quat[geom])
            centre = centre + below
        recording.log(entities.arena_geom(name), rr.Boxes3D(
            half_sizes=[half], centers=[centre], quaternions=[wxyz_to_xyzw(model.geom_quat[geom])],
            colors=[_rgba(model, geom)], fill_mode="solid",
        ), static=True)
    for index, agent in enumerate(agents):  # labelled by index only: ten "unit_i" labels pile up
        geom = _geom_id(model, agent)
        recording.log(entities.unit(agent), rr.Boxes3D(
            half_sizes=[model.geom_size[geom]], centers=[model.geom_pos[geom]],
            quaternions=[wxyz_to_xyzw(model.geom_quat[geom])], colors=[_rgba(model, geom)],
            fill_mode="solid", labels=[str(index)],
        ), static=True)
