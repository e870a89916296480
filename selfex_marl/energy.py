"""An action's energy, as the environment counts it, held within a budget.

The environment counts a cube's energy in a phase as the L1 norm of the force it was
given (the float32 action), and an interval's as the sum of its two phases (Table 2's
EnC). :func:`within_budget` scales a force down to an allowance (:func:`check_budget`
checks a budget); the learned controller
(:mod:`selfex_marl.agents.learned`) and the environment wrapper
:class:`selfex_marl.envs.energy_budget.EnergyBudget` hold a budget per interval with it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

BUDGET_MARGIN = 1e-6
"""How far under what is left a force scaled down is aimed (relative), so that its float32
rounding can never take a cube's interval over the budget."""


def within_budget(force: NDArray, allowance: float) -> NDArray[np.float32]:
    """``force`` as the float32 action the environment gets, scaled down if its energy (L1
    norm, as the environment counts it from the float32 action) is above ``allowance``.

    The result's energy is at most ``allowance``: scaled, it aims ``BUDGET_MARGIN`` under,
    which float32 rounding (a relative 2⁻²⁴ per component) cannot undo.
    """
    action = np.asarray(force, dtype=np.float32)
    energy = float(np.abs(action, dtype=np.float64).sum())
    if energy <= allowance:
        return action
    scale = max(0.0, allowance) / energy * (1.0 - BUDGET_MARGIN)
    return (np.asarray(force, dtype=np.float64) * scale).astype(np.float32)


def check_budget(budget: float | None) -> float | None:
    """``budget`` as a float (None: no budget).

    Raises:
        ValueError: a budget that is not a finite number > 0.
    """
    if budget is None:
        return None
    if isinstance(budget, bool) or not isinstance(budget, (int, float, np.floating)) or not (
            math.isfinite(budget) and budget > 0):
        raise ValueError(f"the energy budget must be a finite number > 0 (energy per cube and interval), got {budget!r}")
    return float(budget)
