"""The episode runtime: the runner, its observers and results, the measures, small I/O helpers.

It stands on :mod:`selfex_marl.envs`, :mod:`selfex_marl.agents` and
:mod:`selfex_marl.messaging`; :mod:`selfex_marl.distributed`, :mod:`selfex_marl.telemetry`,
:mod:`selfex_marl.experiments` and :mod:`selfex_marl.cli` stand on it.
"""

from selfex_marl.runtime.metrics import EpisodeMetrics
from selfex_marl.runtime.observer import EpisodeObserver
from selfex_marl.runtime.pool import AgentLink, AgentLost, AgentPool, InProcessPool
from selfex_marl.runtime.registry import ENTRY_POINT_GROUP, resolve_controller
from selfex_marl.runtime.result import EpisodeResult
from selfex_marl.runtime.runner import CONTROLLERS, AgentFailed, EpisodeRunner, run_episode

__all__ = [
    "ENTRY_POINT_GROUP",
    "resolve_controller",
    "CONTROLLERS", "AgentFailed", "AgentLink", "AgentLost", "AgentPool", "EpisodeMetrics", "EpisodeObserver",
    "EpisodeResult", "EpisodeRunner", "InProcessPool", "run_episode",
]
