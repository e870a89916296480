"""What an episode tells those who watch it (telemetry, progress lines, measures)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from selfex_marl.agents.link import IntervalReport
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime.metrics import EpisodeMetrics

if TYPE_CHECKING:
    from selfex_marl.runtime.result import EpisodeResult


class EpisodeObserver:
    """Hooks called by the runner; subclass and override what you need (telemetry does)."""

    def on_reset(self, env: CreatureEnv) -> None:
        """After ``env.reset``."""

    def on_step(self, env: CreatureEnv, infos: dict[str, dict[str, Any]]) -> None:
        """After every ``env.step``."""

    def on_interval(self, interval: int, reports: dict[str, IntervalReport], metrics: EpisodeMetrics) -> None:
        """After every live agent has adapted at the end of an interval."""

    def on_end(self, result: EpisodeResult) -> None:
        """Once, with the final result (also after a failure)."""

    def on_fault(self, event: dict[str, Any]) -> None:
        """When an agent is lost or gives up a neighbour (only agents in processes can be).

        ``event`` is one entry of :attr:`EpisodeResult.faults`, e.g.
        ``{"agent": "unit_4", "interval": 3, "kind": "kill"}``.
        """
