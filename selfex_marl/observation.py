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
PHASES = ("P", "N")
CLOCK_VALUES = (1.0, -1.0)


def phase_of(observation: NDArray[np.float64]) -> int:
    """Returns 0 (phase P) or 1 (phase N) from the clock in an observation."""
    return 0 if observation[CLOCK_INDEX] > 0 else 1
