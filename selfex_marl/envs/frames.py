"""The one place where the paper's Y-up axes meet MuJoCo's Z-up axes.

The paper's ground is its XZ plane and +Y is up; MuJoCo's ground is its xy plane and
+z is up. We use the right-handed mapping paper (x, y, z) -> MuJoCo (x, -z, y), so the
chain lies along x in both, paper +Y is MuJoCo +z, and paper +Z is MuJoCo -y.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

PAPER_TO_MUJOCO = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""Columns are the MuJoCo images of the paper's unit vectors: ``v_mj = PAPER_TO_MUJOCO @ v_paper``."""


def paper_to_mujoco(vectors: NDArray[np.float64]) -> NDArray[np.float64]:
    """Maps vectors (..., 3) from the paper's axes to MuJoCo's."""
    return np.asarray(vectors, dtype=np.float64) @ PAPER_TO_MUJOCO.T


def mujoco_to_paper(vectors: NDArray[np.float64]) -> NDArray[np.float64]:
    """Maps vectors (..., 3) from MuJoCo's axes to the paper's."""
    return np.asarray(vectors, dtype=np.float64) @ PAPER_TO_MUJOCO


def ground_xz(positions: NDArray[np.float64]) -> NDArray[np.float64]:
    """Returns the paper's ground-plane coordinates (X, Z) of MuJoCo positions (..., 3)."""
    paper = mujoco_to_paper(positions)
    return paper[..., [0, 2]]
