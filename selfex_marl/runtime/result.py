"""What one episode produced: its measures, positions, reports, messages, failure and faults."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from selfex_marl.agents.link import IntervalReport
from selfex_marl.envs.frames import ground_xz
from selfex_marl.messaging.messages import Message
from selfex_marl.runtime.metrics import EpisodeMetrics, centre_travel


@dataclass
class EpisodeResult:
    """What a run produced. ``to_json`` is deterministic: no wall times."""

    controller: str
    seed: int
    metrics: EpisodeMetrics
    cube_edge: float
    """The length net travel is counted in."""
    positions: list[NDArray[np.float64]] = field(default_factory=list)
    """Each cube's centre (n, 3), MuJoCo axes, at reset and after every step."""
    reports: list[dict[str, IntervalReport]] = field(default_factory=list)
    traffic: tuple[Message, ...] = ()
    failure: str | None = None
    faults: list[dict[str, Any]] = field(default_factory=list)
    """Agents lost during the run and the links their neighbours gave up (agents in processes only)."""

    def __repr__(self) -> str:
        # short on purpose: asyncio reprs finished tasks (with their result) on shutdown,
        # and the full dataclass repr of thousands of arrays cost ~0.1 s per run
        return (f"EpisodeResult(controller={self.controller!r}, seed={self.seed}, "
                f"intervals={self.metrics.intervals}, failure={self.failure!r})")

    @property
    def net_travel(self) -> float:
        """The centre's straight-line progress on the ground plane per finished interval, in cube edges
        (:func:`~selfex_marl.runtime.metrics.centre_travel`); NaN when no interval finished."""
        if not self.metrics.intervals:
            return math.nan
        return centre_travel(ground_xz(np.stack(self.positions)), self.metrics.intervals, self.cube_edge)

    @property
    def mutations(self) -> dict[str, int]:
        """α and β mutations over the creature and the episode."""
        alpha = sum(r.alpha for row in self.reports for r in row.values())
        beta = sum(r.beta for row in self.reports for r in row.values())
        return {"alpha": alpha, "beta": beta}

    def to_json(self) -> dict[str, Any]:
        """The run as ``selfex run --json`` writes it."""
        summary = self.metrics.summary()
        return {
            "controller": self.controller,
            "seed": self.seed,
            "intervals": self.metrics.intervals,
            "energy": summary["energy"],
            "avg_delta_s": summary["avg_delta_s"],
            "net_travel": self.net_travel,
            "per_interval": {"energy": self.metrics.energy, "avg_delta_s": self.metrics.avg_delta_s},
            "mutations": self.mutations,
            "failure": self.failure,
            "physics_error": self.metrics.physics_error,
            "faults": [dict(event) for event in self.faults],
        }
