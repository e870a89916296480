"""``selfex baselines``: the five pre-coded patterns beside the paper's Table 2."""

from __future__ import annotations

from collections.abc import Sequence

from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.metrics import EpisodeMetrics
from selfex_marl.experiments.common.paper import TABLE_2
from selfex_marl.runtime import EpisodeObserver, run_episode


def run_pattern(name: str, physics: CreatureConfig, seed: int = 0,
                observers: Sequence[EpisodeObserver] = ()) -> EpisodeMetrics:
    """Plays pattern ``name`` for ``physics.max_intervals`` intervals through the runner; returns the measures."""
    return run_episode(name, physics, seed, observers=observers).metrics


def format_table(results: dict[str, dict[str, float]]) -> str:
    """Formats measured rows beside Table 2 as a Markdown table."""
    lines = [
        "| MP | EnC_tot | paper | avgΔS | paper |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, row in results.items():
        paper = TABLE_2.get(name, {})
        lines.append(
            f"| {name} | {row['energy']:.2f} | {paper.get('energy', float('nan')):.2f} "
            f"| {row['avg_delta_s']:.3f} | {paper.get('avg_delta_s', float('nan')):.2f} |"
        )
    return "\n".join(lines)
