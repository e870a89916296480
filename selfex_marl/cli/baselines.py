"""``selfex baselines``: the five pre-coded patterns beside the paper's Table 2."""

from __future__ import annotations

import argparse
from dataclasses import replace

from selfex_marl.cli.arguments import positive_int
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.baselines import format_table, run_pattern
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.io import ensure_writable, write_json


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``baselines`` command."""
    parser = subparsers.add_parser("baselines", help="run the five pre-coded patterns (Table 2's rows)")
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per pattern (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="environment seed (default 0)")
    parser.add_argument("--json", metavar="PATH", help="write {pattern: {energy, avg_delta_s}} here")
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex baselines``."""
    if args.json:
        ensure_writable(args.json, "--json")
    config = replace(config, max_intervals=args.intervals)
    results = {}
    for name in PATTERN_NAMES:
        metrics = run_pattern(name, config, seed=args.seed)
        if metrics.physics_error:
            print(f"{name}: {metrics.physics_error} after {metrics.intervals} intervals")
        results[name] = metrics.summary()
    print(format_table(results))
    if args.json:
        write_json(args.json, results)
        print(f"wrote {args.json}")
    return 0
