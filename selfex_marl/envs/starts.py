"""Where an episode starts: the paper's plain start, or the straight chain moved a little.

The plain start (:data:`PLAIN_START`) is the chain at rest, straight along x in the
middle of the arena, as the model is built. A jittered start turns the whole creature
about the vertical, shifts it on the floor and turns each cube a little about its own
vertical axis. The patterns are chaotic (a few percent of force can double a pattern's
avgΔS) and the paper notes that "the performance varies according to the orientation
of the constituent units", so a result from one start is one point of a spread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

YAW_JITTER = math.radians(10.0)
"""A jittered start at noise scale 1 turns the whole creature by up to this about the vertical."""
SHIFT_JITTER = 0.5
"""... and shifts it by up to this (cube edges) along each floor axis."""
CUBE_YAW_JITTER = math.radians(0.5)
"""... and turns each cube by up to this about its own vertical axis."""


@dataclass(frozen=True)
class StartCondition:
    """A starting pose of the creature: the straight chain, moved a little."""

    yaw: float = 0.0
    """The whole creature's turn about the vertical through the arena's centre (rad)."""
    shift: tuple[float, float] = (0.0, 0.0)
    """Its shift along MuJoCo x and y (cube edges)."""
    cube_yaws: tuple[float, ...] = ()
    """Each cube's extra turn about its own vertical axis (rad); empty = none."""

    @property
    def is_plain(self) -> bool:
        """Whether this is the plain start (then nothing is moved)."""
        return self.yaw == 0.0 and self.shift == (0.0, 0.0) and not any(self.cube_yaws)

    def qpos(self, plain: NDArray[np.float64], edge: float) -> NDArray[np.float64]:
        """The chain's free-joint positions in this pose, from the plain start's (``model.qpos0``).

        ``cube_yaws`` must be empty or hold one angle per cube.
        """
        cubes = np.array(plain, dtype=np.float64).reshape(-1, 7)  # per cube: x, y, z, quaternion
        if self.is_plain:
            return cubes.ravel()
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        x, y = cubes[:, 0].copy(), cubes[:, 1].copy()
        cubes[:, 0] = c * x - s * y + self.shift[0] * edge
        cubes[:, 1] = s * x + c * y + self.shift[1] * edge
        yaws = np.full(len(cubes), self.yaw) + (np.asarray(self.cube_yaws) if self.cube_yaws else 0.0)
        for quaternion, angle in zip(cubes[:, 3:], yaws):
            turn = np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])
            out = np.empty(4)
            mujoco.mju_mulQuat(out, turn, quaternion)
            quaternion[:] = out
        return cubes.ravel()


PLAIN_START = StartCondition()
"""The paper's plain start: the chain straight along x, at rest, in the arena's middle."""


def draw_start(rng: np.random.Generator, n_units: int, scale: float = 1.0) -> StartCondition:
    """Draws a jittered start, each jitter uniform within ``scale`` times its amplitude.

    At ``scale`` 1: a yaw within ±:data:`YAW_JITTER`, a shift within ±:data:`SHIFT_JITTER`
    edges along x and y, each cube's yaw within ±:data:`CUBE_YAW_JITTER`, drawn in that
    order from ``rng``.
    """
    return StartCondition(
        yaw=float(rng.uniform(-YAW_JITTER * scale, YAW_JITTER * scale)),
        shift=tuple(float(v) for v in rng.uniform(-SHIFT_JITTER * scale, SHIFT_JITTER * scale, 2)),
        cube_yaws=tuple(float(v) for v in rng.uniform(-CUBE_YAW_JITTER * scale, CUBE_YAW_JITTER * scale, n_units)),
    )
