"""The quick start's experiment: the five patterns and SelfEx on one seed, SelfEx recorded.

A small Table 2 beside the paper's (one seed and a few dozen intervals, where the paper
averages 10 SelfEx runs), and a rerun recording of the SelfEx run with every message
between the units. ``selfex demo`` (``selfex_marl.cli.demo``) runs it and prints it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from selfex_marl.agents.antibody import Repertoire
from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime import EpisodeObserver, run_episode
from selfex_marl.telemetry import RunRecorder

CONTROLLERS = (*PATTERN_NAMES, "selfex")
"""The demo's runs, in order: Table 1's patterns, then SelfEx."""


@dataclass
class DemoResult:
    """Each run's row of the small Table 2, and what went wrong, if anything."""

    rows: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Table 2's label (``Type1`` .. ``Type5``, ``SelfEx``) -> mean EnC_tot and avgΔS per
    interval, intervals run and seed; SelfEx's also its mutations and message count."""
    problems: list[str] = field(default_factory=list)
    """One line per run that stopped early (an agent failure or a physics blow-up)."""


def run_demo(
    config: CreatureConfig, selfex_config: SelfExConfig, repertoires: Sequence[Repertoire], *, intervals: int,
    seed: int, rrd: Path, observers: Sequence[EpisodeObserver] = (), on_start: Callable[[str], None] | None = None,
) -> DemoResult:
    """Runs every controller of :data:`CONTROLLERS` for ``intervals`` intervals on ``seed``; records SelfEx.

    Args:
        config: the creature.
        selfex_config: the lymphnodes' constants.
        repertoires: the pre-experiment's repertoires, one per unit.
        intervals: intervals per run.
        seed: the seed of every run.
        rrd: where the SelfEx run's recording goes (replaced if it exists).
        observers: observers of every run (e.g. a progress bar).
        on_start: called with each controller's name before its run.
    """
    result = DemoResult()
    config = replace(config, max_intervals=intervals)
    for name in CONTROLLERS:
        if on_start is not None:
            on_start(name)
        if name == "selfex":
            with RunRecorder(rrd, config, controller=name, seed=seed, selfex_config=selfex_config) as recorder:
                run = run_episode(name, config, seed, selfex_config=selfex_config,
                                  repertoires=repertoires, record_messages=True, observers=[*observers, recorder])
        else:
            run = run_episode(name, config, seed, observers=observers)
        for problem in (run.failure, run.metrics.physics_error):
            if problem:
                result.problems.append(f"{name}: stopped early after {run.metrics.intervals} intervals: {problem}")
        row = {**run.metrics.summary(), "intervals": run.metrics.intervals, "seed": seed}
        if name == "selfex":
            row |= {"mutations": run.mutations, "messages": len(run.traffic)}
        result.rows["SelfEx" if name == "selfex" else name] = row
    return result
