"""Which cubes touch which walls: read from MuJoCo's contact list."""

from __future__ import annotations

import mujoco
import numpy as np

from selfex_marl.envs.creature_model import WALLS, unit_name


class WallContacts:
    """Finds the active contacts between a unit's cube and a wall.

    Args:
        model: a creature model (geoms named ``unit_i`` and as in :data:`WALLS`).
        n_units: how many units the model has.
    """

    def __init__(self, model: mujoco.MjModel, n_units: int) -> None:
        def geom(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

        self._unit = np.full(model.ngeom, -1)  # geom id -> unit index, or -1
        self._unit[[geom(unit_name(i)) for i in range(n_units)]] = range(n_units)
        self._wall = np.full(model.ngeom, -1)  # geom id -> index in WALLS, or -1
        self._wall[[geom(w) for w in WALLS]] = range(len(WALLS))

    def find(self, data: mujoco.MjData) -> tuple[int, frozenset[tuple[int, int]]]:
        """Returns the number of cube-wall contacts and the (unit index, wall index) pairs touching."""
        if data.ncon == 0:
            return 0, frozenset()
        contacts = data.contact
        units, walls = self._unit[contacts.geom], self._wall[contacts.geom]
        unit_first = (units[:, 0] >= 0) & (walls[:, 1] >= 0)
        hit = (unit_first | ((units[:, 1] >= 0) & (walls[:, 0] >= 0))) & (contacts.exclude == 0)
        count = int(hit.sum())
        if not count:
            return 0, frozenset()
        unit = np.where(unit_first, units[:, 0], units[:, 1])[hit]
        wall = np.where(unit_first, walls[:, 1], walls[:, 0])[hit]
        return count, frozenset(zip(unit.tolist(), wall.tolist()))
