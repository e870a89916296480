"""The antibodies of one lymphnode as a struct of arrays (``docs/selfex.md``, "State").

An antibody is ⟨condition, action, expected utility⟩: condition = an orientation q of
the unit, action = the force per clock phase in the unit's own (paper) frame, utility =
(ΔS_exp, EnC). Its stimulus and concentration are the lymphnode's state, not the
antibody's: a :class:`Repertoire` never changes, appending returns a new one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

ORIGIN_ALPHA = -1
"""``origin`` of an antibody created by an α mutation (its parents are in the IntervalReport)."""
ORIGIN_BETA = -2
"""``origin`` of an antibody created by a β mutation."""

_UNIT_NORM_TOLERANCE = 1e-6  # |‖q‖ − 1| accepted for a condition
_L1_TOLERANCE = 1e-9  # rounding slack on |m|_1 <= 1 and EnC <= 2 (means of valid actions)


@dataclass(frozen=True, slots=True, eq=False)
class Repertoire:
    """M antibodies, row i of every array being antibody i (its id).

    Arrays are converted to float64 / int64 copies and made read-only.

    Raises:
        ValueError: on inconsistent shapes, non-finite values, a condition that is not a
            unit quaternion, a phase force with |m|_1 > 1, or EnC outside [0, 2].
    """

    conditions: NDArray[np.float64]
    """q: (M, 4) unit quaternions (w, x, y, z), the orientation each antibody matches."""
    actions: NDArray[np.float64]
    """(M, 2, 3) force per phase in the paper frame; index 0 = phase P, 1 = phase N."""
    expected_distance: NDArray[np.float64]
    """ΔS_exp: (M,) expected displacement of the unit in one interval."""
    energy: NDArray[np.float64]
    """EnC: (M,) expected energy of the unit in one interval, in [0, 2]."""
    origin: NDArray[np.int64]
    """(M,) pattern id (0..4 for Type1..Type5), ORIGIN_ALPHA or ORIGIN_BETA."""

    def __post_init__(self) -> None:
        arrays = {
            "conditions": _frozen(self.conditions, np.float64),
            "actions": _frozen(self.actions, np.float64),
            "expected_distance": _frozen(self.expected_distance, np.float64),
            "energy": _frozen(self.energy, np.float64),
            "origin": _frozen(self.origin, np.int64),
        }
        for name, array in arrays.items():
            object.__setattr__(self, name, array)
        m = len(self.expected_distance)
        shapes = {"conditions": (m, 4), "actions": (m, 2, 3), "expected_distance": (m,), "energy": (m,), "origin": (m,)}
        for name, shape in shapes.items():
            if arrays[name].shape != shape:
                raise ValueError(f"Repertoire.{name} must have shape {shape}, got {arrays[name].shape}")
        for name in ("conditions", "actions", "expected_distance", "energy"):
            if not np.all(np.isfinite(arrays[name])):
                raise ValueError(f"Repertoire.{name} must be finite")
        norms = np.linalg.norm(self.conditions, axis=1)
        if np.any(np.abs(norms - 1.0) > _UNIT_NORM_TOLERANCE):
            raise ValueError(f"Repertoire.conditions must be unit quaternions, got norms {norms}")
        if np.any(np.abs(self.actions).sum(axis=2) > 1.0 + _L1_TOLERANCE):
            raise ValueError("Repertoire.actions must have |m|_1 <= 1 in each phase")
        if np.any(self.expected_distance < 0.0):
            raise ValueError("Repertoire.expected_distance must be >= 0")
        if np.any((self.energy < 0.0) | (self.energy > 2.0 + _L1_TOLERANCE)):
            raise ValueError("Repertoire.energy must be in [0, 2]")
        if np.any(self.origin < ORIGIN_BETA):
            raise ValueError(f"Repertoire.origin must be >= 0 (pattern), ORIGIN_ALPHA or ORIGIN_BETA, got {self.origin}")

    def __len__(self) -> int:
        return len(self.expected_distance)

    def append(
        self,
        condition: ArrayLike,
        action: ArrayLike,
        expected_distance: float,
        energy: float,
        origin: int,
    ) -> Repertoire:
        """Returns a new repertoire with one antibody added as the last id (M).

        Args:
            condition: (4,) unit quaternion.
            action: (2, 3) force per phase.
            expected_distance: ΔS_exp.
            energy: EnC.
            origin: pattern id, ORIGIN_ALPHA or ORIGIN_BETA.
        """
        return Repertoire(
            conditions=np.vstack([self.conditions, np.reshape(condition, (1, 4))]),
            actions=np.concatenate([self.actions, np.reshape(action, (1, 2, 3))]),
            expected_distance=np.append(self.expected_distance, expected_distance),
            energy=np.append(self.energy, energy),
            origin=np.append(self.origin, origin),
        )


def _frozen(values: ArrayLike, dtype: type) -> NDArray:
    array = np.array(values, dtype=dtype)  # a copy: the caller's array stays writable
    array.flags.writeable = False
    return array
