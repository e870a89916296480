"""``selfex baselines``: the five pre-coded patterns beside the paper's Table 2."""

from __future__ import annotations

import argparse
from dataclasses import replace

from selfex_marl.cli.arguments import add_command, non_negative_int, path_argument, positive_int
from selfex_marl.cli.progress import IntervalProgress, progress_bar
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.baselines import format_table, run_pattern
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.io import ensure_writable, write_result


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``baselines`` command."""
    parser = add_command(
        subparsers, "baselines",
        description="Runs each pattern of Table 1 and prints its mean EnC_tot and avgΔS per interval beside "
                    "the paper's Table 2.",
        examples=["selfex baselines --intervals 50 --json out/baselines.json"],
    )
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per pattern")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="environment seed (perturbations, if any are on)")
    parser.add_argument("--json", metavar="PATH", type=path_argument,
                        help="write {pattern: {energy, avg_delta_s}} here")
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex baselines``."""
    if args.json is not None:
        ensure_writable(args.json, "--json")
    physics = replace(physics, max_intervals=args.intervals)
    results = {}
    with progress_bar(args.intervals * len(PATTERN_NAMES), "baselines") as bar:
        for name in PATTERN_NAMES:
            bar.set_postfix_str(name)
            metrics = run_pattern(name, physics, seed=args.seed, observers=[IntervalProgress(bar)])
            if metrics.physics_error:
                bar.write(f"{name}: {metrics.physics_error} after {metrics.intervals} intervals")
            results[name] = metrics.summary()
    print(format_table(results))
    if args.json is not None:
        write_result(args.json, results, physics)
        print(f"wrote {args.json}")
    return 0
