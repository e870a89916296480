"""``selfex walls``: the command line of :mod:`selfex_marl.experiments.walls.study`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    best_selfex,
    executor_from,
    seed_list,
    seed_text,
)
from selfex_marl.cli.settings import Reads, add_settings, settings_from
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
    add_settings(parser, walls.Settings, {"best": Reads(best_selfex), "seeds": Reads(seed_list, seed_text),
                                          "intervals": Reads(int), "stuck_threshold": Reads(float)})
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
    settings = settings_from(walls.Settings, args)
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
