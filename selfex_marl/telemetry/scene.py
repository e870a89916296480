"""The static part of a recording: world axes, the arena and each cube's box."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from selfex_marl.envs.creature_model import WALLS
from selfex_marl.envs.engine import SceneBox
from selfex_marl.telemetry import entities

_FLOOR = "floor"


def wxyz_to_xyzw(quaternions: NDArray[np.float64]) -> NDArray[np.float64]:
    """MuJoCo's (w, x, y, z) quaternions, last axis, as rerun's (x, y, z, w)."""
    return quaternions[..., [1, 2, 3, 0]]


def log_scene(recording: rr.RecordingStream, scene: Sequence[SceneBox], agents: Sequence[str]) -> None:
    """Logs, as static data, the world's axes, the floor, the walls and every cube's box.

    ``scene`` is the engine's (``Engine.scene``), so it is what the engine simulates. A
    cube's box is logged in its body frame on :func:`entities.unit`, which its pose moves,
    and labelled with its index in the chain (``unit_3``'s box reads 3).
    """
    recording.log(entities.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # MuJoCo's axes: z up
    boxes = {box.name: box for box in scene}
    missing = [name for name in (_FLOOR, *WALLS, *agents) if name not in boxes]
    if missing:
        raise ValueError(f"the scene has no box named {missing}")
    for name in (_FLOOR, *WALLS):
        recording.log(entities.arena_geom(name), _boxes(boxes[name]), static=True)
    for index, agent in enumerate(agents):  # labelled by index only: ten "unit_i" labels pile up
        recording.log(entities.unit(agent), _boxes(boxes[agent], label=str(index)), static=True)


def _boxes(box: SceneBox, label: str | None = None) -> rr.Boxes3D:
    rgba = np.round(np.clip(box.rgba, 0.0, 1.0) * 255).astype(np.uint8)
    return rr.Boxes3D(half_sizes=[box.half_size], centers=[box.centre],
                      quaternions=[wxyz_to_xyzw(np.asarray(box.quaternion))], colors=[rgba], fill_mode="solid",
                      **({"labels": [label]} if label is not None else {}))
