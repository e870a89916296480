"""Per-interval measures of an episode, gathered from the environment's infos."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np


@dataclass
class EpisodeMetrics:
    """EnC_tot and avgΔS of every finished interval, and each unit's share.

    Feed it every step's ``infos``; an interval counts once its N step is seen.
    """

    agents: tuple[str, ...]
    unit_energy: list[list[float]] = field(default_factory=list)
    """Per interval, each unit's energy (P + N), in agent order."""
    unit_delta_s: list[list[float]] = field(default_factory=list)
    """Per interval, each unit's ΔS, in agent order."""
    physics_error: str | None = None

    def add_step(self, infos: Mapping[str, Mapping[str, Any]]) -> None:
        """Records one step's infos; only interval-end steps add a row."""
        for info in infos.values():
            if "physics_error" in info:
                self.physics_error = info["physics_error"]
                return
        first = next(iter(infos.values()), None)
        if first is None or "delta_s" not in first:
            return
        self.unit_energy.append([infos[a]["interval_energy"] if a in infos else 0.0 for a in self.agents])
        self.unit_delta_s.append([infos[a]["delta_s"] if a in infos else 0.0 for a in self.agents])

    @property
    def intervals(self) -> int:
        """Number of finished intervals."""
        return len(self.unit_energy)

    @property
    def energy(self) -> list[float]:
        """EnC_tot per interval: the creature's energy, summed over units."""
        return [float(sum(row)) for row in self.unit_energy]

    @property
    def avg_delta_s(self) -> list[float]:
        """avgΔS per interval: ΔS averaged over the units."""
        return [float(np.mean(row)) for row in self.unit_delta_s]

    def summary(self) -> dict[str, float]:
        """Means over intervals of EnC_tot and avgΔS (NaN when no interval finished)."""
        if not self.intervals:
            return {"energy": float("nan"), "avg_delta_s": float("nan")}
        return {"energy": float(np.mean(self.energy)), "avg_delta_s": float(np.mean(self.avg_delta_s))}


def centre_travel(unit_xz: Any, intervals: int, edge: float) -> float:
    """Net travel: the straight-line distance of the creature's centre (the mean of its cubes,
    in the paper's XZ plane; ``unit_xz`` per step, (steps, n, 2)) from the start to the end of
    ``intervals`` intervals, per interval (cube edges); NaN for none.

    avgΔS counts every unit's displacement, wiggling included; this counts progress only.
    """
    if not intervals:
        return math.nan
    xz = np.asarray(unit_xz, dtype=float).mean(axis=1)
    return float(np.linalg.norm(xz[2 * intervals] - xz[0]) / edge / intervals)
