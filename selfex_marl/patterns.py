"""The five pre-coded movement patterns of the paper's Table 1, as data, and their player.

Each pattern gives, for each of the 10 units, the force direction in phase P and phase N
of the clock, in the unit's own frame with the paper's axis labels; ``/`` is no force.
All forces have magnitude 1, so a unit's energy per interval is the number of non-``/``
entries, and the creature's ``EnC_tot`` per interval is 12, 15, 10, 12, 15.

For a chain of ``n`` units other than 10, unit ``i`` plays the column
``floor(i * 10 / n)`` of the table: the table is stretched (or sampled) over the chain by
relative position (a choice, ``docs/environment.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

TABLE_1: dict[str, tuple[str, ...]] = {
    #         u0      u1      u2      u3      u4      u5      u6      u7      u8      u9
    "Type1": ("+X /", "+X /", "+X /", "+Y /", "+Y /", "+Y /", "+Y /", "+Y /", "-X +X", "-X +X"),
    "Type2": ("+X +Y", "+X /", "+X /", "+X -Z", "+Y -Z", "+Y -Z", "/ -Z", "-X /", "-X /", "-X +Y"),
    "Type3": ("+X /", "+X /", "+Y /", "+Y /", "+Y /", "+Y /", "/ -Z", "/ -Z", "/ -Z", "/ -Z"),
    "Type4": ("+Y +Z", "+Y +Z", "+Y +Z", "+Y +Z", "/ /", "/ /", "+Z /", "+Z /", "+Z /", "+Z /"),
    "Type5": ("-Z /", "-Z /", "-Z /", "-Z /", "-Z /", "-X +Z", "-X +Z", "-X +Z", "-X +Z", "-X +Z"),
}
"""Table 1: per unit, ``"<P> <N>"`` force directions."""

TABLE_1_ENERGY: dict[str, int] = {"Type1": 12, "Type2": 15, "Type3": 10, "Type4": 12, "Type5": 15}
"""Table 1's last column, EnC_tot per interval, for checking."""

PATTERN_NAMES: tuple[str, ...] = tuple(TABLE_1)
TABLE_UNITS = 10
_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def parse_direction(token: str) -> NDArray[np.float64]:
    """Returns the unit force vector of a Table 1 entry (``"+X"``, ``"-Z"``, ``"/"``)."""
    force = np.zeros(3)
    if token == "/":
        return force
    if len(token) != 2 or token[0] not in "+-" or token[1] not in _AXIS_INDEX:
        raise ValueError(f"bad Table 1 entry {token!r}: expected '/', or a sign and one of X, Y, Z")
    force[_AXIS_INDEX[token[1]]] = 1.0 if token[0] == "+" else -1.0
    return force


def table_column(unit: int, n_units: int) -> int:
    """Returns the Table 1 column that unit ``unit`` of an ``n_units`` chain plays."""
    if not 0 <= unit < n_units:
        raise ValueError(f"unit {unit} is outside a chain of {n_units} units")
    return unit * TABLE_UNITS // n_units


def pattern_actions(name: str, n_units: int = TABLE_UNITS) -> NDArray[np.float64]:
    """Returns the forces of pattern ``name`` as an array (n_units, 2, 3): unit, phase (P, N), axis.

    Raises:
        KeyError: ``name`` is not one of :data:`PATTERN_NAMES`.
    """
    if name not in TABLE_1:
        raise KeyError(f"unknown pattern {name!r}; known: {list(PATTERN_NAMES)}")
    row = TABLE_1[name]
    actions = np.zeros((n_units, 2, 3))
    for unit in range(n_units):
        p_token, n_token = row[table_column(unit, n_units)].split()
        actions[unit] = parse_direction(p_token), parse_direction(n_token)
    return actions


@dataclass(frozen=True)
class PatternController:
    """Plays one unit's part of a pattern from the clock signal alone.

    Args:
        forces: (2, 3) force for phase P and phase N (paper axes, unit frame).
    """

    forces: NDArray[np.float64]

    @classmethod
    def for_unit(cls, name: str, unit: int, n_units: int = TABLE_UNITS) -> "PatternController":
        """Returns the controller of unit ``unit`` for pattern ``name``."""
        return cls(pattern_actions(name, n_units)[unit])

    def act(self, clock: float) -> NDArray[np.float32]:
        """Returns the force for the phase the clock shows (+1: P, -1: N)."""
        return self.forces[0 if clock > 0 else 1].astype(np.float32)
