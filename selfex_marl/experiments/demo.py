"""The quick start's experiment: the five patterns and SelfEx on one seed, SelfEx recorded.

A small Table 2 beside the paper's (one seed and a few dozen intervals, where the paper
averages 10 SelfEx runs), and a rerun recording of the SelfEx run with every message
between the units. ``selfex demo`` (``selfex_marl.cli.demo``) runs it and prints it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from selfex_marl.config import CreatureConfig
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime import EpisodeObserver, run_episode
from selfex_marl.runtime.registry import resolve_controller
from selfex_marl.telemetry import RunRecorder

CONTROLLERS = (*PATTERN_NAMES, "selfex")
"""The demo's runs, in order: Table 1's patterns, then SelfEx."""
RECORDED = "selfex"
"""The run the demo records (with its messages)."""
LABELS = {"selfex": "SelfEx"}
"""Table 2's label of a controller, where it is not its name."""


@dataclass
class DemoResult:
    """Each run's row of the small Table 2, and what went wrong, if anything."""

    rows: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Table 2's label (``Type1`` .. ``Type5``, ``SelfEx``) -> mean EnC_tot and avgΔS per
    interval, intervals run and seed; SelfEx's also its mutations and message count."""
    problems: list[str] = field(default_factory=list)
    """One line per run that stopped early (an agent failure or a physics blow-up)."""


def run_demo(
    physics: CreatureConfig, options: Mapping[str, Mapping[str, Any]], *, intervals: int, seed: int, rrd: Path,
    observers: Sequence[EpisodeObserver] = (), on_start: Callable[[str], None] | None = None,
) -> DemoResult:
    """Runs every controller of :data:`CONTROLLERS` for ``intervals`` intervals on ``seed``; records :data:`RECORDED`.

    Args:
        physics: the creature.
        options: each controller's options by name (none: its defaults), before its ``prepare``.
        intervals: intervals per run.
        seed: the seed of every run.
        rrd: where the recorded run goes (replaced if it exists).
        observers: observers of every run (e.g. a progress bar).
        on_start: called with each controller's name before its run.
    """
    result = DemoResult()
    physics = replace(physics, max_intervals=intervals)
    for name in CONTROLLERS:
        if on_start is not None:
            on_start(name)
        prepared = resolve_controller(name).prepare(physics, options.get(name))
        with RunRecorder(rrd, physics, controller=name, seed=seed, options=prepared) if name == RECORDED \
                else contextlib.nullcontext() as recorder:
            run = run_episode(name, physics, seed, options=prepared, record_messages=name == RECORDED,
                              observers=[*observers, *([recorder] if recorder else [])])
        for problem in (run.failure, run.metrics.physics_error):
            if problem:
                result.problems.append(f"{name}: stopped early after {run.metrics.intervals} intervals: {problem}")
        row = {**run.metrics.summary(), "intervals": run.metrics.intervals, "seed": seed}
        if name == RECORDED:
            row |= {"mutations": run.mutations, "messages": len(run.traffic)}
        result.rows[LABELS.get(name, name)] = row
    return result
