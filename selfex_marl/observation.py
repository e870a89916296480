"""The layout of an agent's observation, shared by the environment and the agents.

Kept free of MuJoCo so that ``agents/`` can read observations without importing physics.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

OBS_SIZE = 14
ORIENTATION = slice(0, 4)
"""Quaternion (w, x, y, z), world frame."""
POSITION = slice(4, 7)
LINEAR_VELOCITY = slice(7, 10)
ANGULAR_VELOCITY = slice(10, 13)
CLOCK_INDEX = 13
"""+1: the coming step is phase P; -1: phase N."""
LINEAR_VELOCITY_LIMIT = 10.0
"""Bound of each linear velocity component, in cube edges per second (observations are
clipped to it). The calibrated creature moves at under 1 edge/s; a fall from 5 edges
reaches about 10."""
ANGULAR_VELOCITY_LIMIT = 20.0
"""Bound of each angular velocity component, rad/s (observations are clipped to it)."""
PHASES = ("P", "N")
CLOCK_VALUES = (1.0, -1.0)


def phase_of(observation: NDArray[np.float64]) -> int:
    """Returns 0 (phase P) or 1 (phase N) from the clock in an observation."""
    return 0 if observation[CLOCK_INDEX] > 0 else 1
