"""``selfex pre-experiment``: runs (or finds cached) the pre-experimental phase."""

from __future__ import annotations

import argparse
from pathlib import Path

from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.pre_experiment import CACHE_ENV, run_pre_experiment


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``pre-experiment`` command."""
    parser = subparsers.add_parser("pre-experiment", help="run (or find cached) the pre-experimental phase")
    parser.add_argument("--refresh", action="store_true", help="run it again even if cached")
    parser.add_argument("--cache-dir", type=Path, help=f"cache folder (default ${CACHE_ENV} or ~/.cache/selfex-marl)")
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex pre-experiment``."""
    result = run_pre_experiment(config, args.selfex_config, cache_dir=args.cache_dir, refresh=args.refresh)
    state = "found in cache" if result.from_cache else "ran and cached"
    counts = sorted({len(r) for r in result.repertoires})
    print(f"pre-experiment {state}: {result.cache_path}")
    print(f"{len(result.repertoires)} units x {counts[0]} antibodies")
    return 0
