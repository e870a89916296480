"""``selfex baselines``: the five pre-coded patterns beside the paper's Table 2."""

from __future__ import annotations

import argparse
from dataclasses import replace

from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.arguments import non_negative_int, path_argument, positive_int
from selfex_marl.experiments.io import ensure_writable, write_json
from selfex_marl.experiments.metrics import EpisodeMetrics
from selfex_marl.experiments.paper import TABLE_2
from selfex_marl.experiments.runner import run_episode
from selfex_marl.patterns import PATTERN_NAMES


def run_pattern(name: str, config: CreatureConfig, seed: int = 0) -> EpisodeMetrics:
    """Plays pattern ``name`` for ``config.max_intervals`` intervals through the runner; returns the measures."""
    return run_episode(name, config, seed).metrics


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


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``baselines`` command."""
    parser = subparsers.add_parser("baselines", help="run the five pre-coded patterns (Table 2's rows)")
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per pattern (default 50)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="environment seed (default 0)")
    parser.add_argument("--json", metavar="PATH", type=path_argument, help="write {pattern: {energy, avg_delta_s}} here")
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex baselines``."""
    if args.json is not None:
        ensure_writable(args.json, "--json")
    config = replace(config, max_intervals=args.intervals)
    results = {}
    for name in PATTERN_NAMES:
        metrics = run_pattern(name, config, seed=args.seed)
        if metrics.physics_error:
            print(f"{name}: {metrics.physics_error} after {metrics.intervals} intervals")
        results[name] = metrics.summary()
    print(format_table(results))
    if args.json is not None:
        write_json(args.json, results)
        print(f"wrote {args.json}")
    return 0
