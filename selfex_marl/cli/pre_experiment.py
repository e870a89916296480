"""``selfex pre-experiment``: runs (or finds cached) the pre-experimental phase."""

from __future__ import annotations

import argparse

from selfex_marl.cli.arguments import add_cache_dir, add_command
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.pre_experiment import run_pre_experiment


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``pre-experiment`` command."""
    parser = add_command(
        subparsers, "pre-experiment",
        description="Runs each pattern with random perturbations and seeds every unit's lymphnode from what it "
                    "saw (or finds the result cached for this physics and these SelfEx constants), and says "
                    "where the cache is.",
        examples=["selfex pre-experiment --refresh"],
    )
    parser.add_argument("--refresh", action="store_true", help="run it again even if cached")
    add_cache_dir(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex pre-experiment``."""
    result = run_pre_experiment(physics, args.selfex_config, cache_dir=args.cache_dir, refresh=args.refresh)
    state = "found in cache" if result.from_cache else "ran and cached"
    counts = sorted({len(r) for r in result.repertoires})
    print(f"pre-experiment {state}: {result.cache_path}")
    print(f"{len(result.repertoires)} units x {counts[0]} antibodies")
    return 0
