"""``selfex walls``: the command line of :mod:`selfex_marl.experiments.walls.study`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    executor_from,
    positive_int,
    read_best_selfex,
    seed_list,
)
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.walls import study as walls
from selfex_marl.processes import describe, exit_status


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``walls`` command."""
    parser = add_command(
        subparsers, "walls",
        description=walls.__doc__,
        examples=["selfex walls --best out/search/best.json --seeds 10-19 --out out/walls --workers 2",
                  "selfex walls --best out/search/best.json --out out/walls --report-only   # the report again"],
    )
    parser.add_argument("--best", type=Path, help="a best.json of selfex search: its constants run too, as 'SelfEx best'")
    parser.add_argument("--seeds", type=seed_list, default="10-19", help="seeds")
    parser.add_argument("--intervals", type=positive_int, default=190, help="intervals per run")
    parser.add_argument("--stuck-threshold", type=float, default=0.05,
                        help="avgΔS (cube edges) below which an interval at a wall counts as stuck")
    add_cache_dir(parser)
    parser.add_argument("--out", type=Path, required=True, help="output folder: walls.md, walls.json, walls.png, runs/")
    parser.add_argument("--report-only", action="store_true",
                        help="write walls.md and walls.json again from the per-run measures in OUT/walls.json, "
                             "without running anything (the same options as the run that made it; walls.png "
                             "is left as it is)")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex walls`` (:func:`~selfex_marl.experiments.walls.study.walls`, or
    :func:`~selfex_marl.experiments.walls.study.rebuild`) and prints its table."""
    settings = walls.Settings(seeds=args.seeds, intervals=args.intervals, stuck_threshold=args.stuck_threshold,
                              best=None if args.best is None else read_best_selfex(args.best),
                              cache_dir=args.cache_dir)
    if args.report_only:
        walls.rebuild(args.out, physics, args.selfex_config, settings)
    else:
        try:
            walls.walls(args.out, physics, args.selfex_config, settings, executor_from(args),
                        allow_version_mix=args.allow_version_mix)
        except KeyboardInterrupt as interrupt:
            print(f"{describe(interrupt)}: finished runs are in {args.out / 'runs'}; the same command resumes",
                  file=sys.stderr)
            return exit_status(interrupt)
    print((args.out / "walls.md").read_text().split("## Every run")[0])
    print(f"wrote {args.out}/walls.md, walls.json" + ("" if args.report_only else ", walls.png"))
    return 0
