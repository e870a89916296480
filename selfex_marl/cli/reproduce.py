"""``selfex reproduce``: the command line of :mod:`selfex_marl.experiments.reproduce.study`."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    add_start_noise,
    best_selfex,
    check_start_noise_alone,
    executor_from,
    path_argument,
    non_negative_int,
)
from selfex_marl.cli.settings import Reads, add_settings, settings_from
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.executor import Executor
from selfex_marl.experiments.reproduce import study as reproduce
from selfex_marl.experiments.fixed_mix import study as fixed_mix
from selfex_marl.experiments.common.rows import extra_rows
from selfex_marl.processes import describe, exit_status


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``reproduce`` command."""
    parser = add_command(
        subparsers, "reproduce",
        description=reproduce.__doc__,
        examples=["selfex reproduce --out out/reproduce", "selfex reproduce --out out/quick --runs 2 --intervals 10 "
                  "--long-intervals 20   # a few minutes"],
    )
    add_settings(parser, reproduce.Settings, {"runs": Reads(int)})
    add_start_noise(parser, reproduce.Settings)
    add_settings(parser, reproduce.Settings, {"best": Reads(best_selfex, metavar="FILE")})
    parser.add_argument("--fixed-mix", type=Path, metavar="FILE",
                        help="a fixed_mix.json of selfex fixed-mix: its best mix found gets a row, instead of "
                             "searching one here")
    add_settings(parser, reproduce.Settings, {"intervals": Reads(int), "long_intervals": Reads(int)})
    add_executor_arguments(parser)
    add_settings(parser, reproduce.Settings, {"stuck_threshold": Reads(float)})
    parser.add_argument("--fixed-mix-evaluations", "--upper-bound-evaluations", type=non_negative_int, default=120,
                        help="evaluations at most of the offline CMA-ES search (selfex fixed-mix's, over the starts of "
                             "seeds 100-104, until it stalls) for Table 2's fixed-mix row, unless --fixed-mix gives "
                             "one (0 and no --fixed-mix: no row)")
    add_cache_dir(parser)
    parser.add_argument("--out", type=path_argument, required=True, help="output folder (created if missing)")
    parser.add_argument("--controller", metavar="NAME", action="append", default=[],
                        help="repeatable: an extra row for another controller (an entry point or "
                             "package.module:factory), run over the SelfEx seeds; see docs/controllers.md")
    parser.set_defaults(handler=main)


def mix_search(args: argparse.Namespace, physics: CreatureConfig) -> Callable[[Executor, Path], Any]:
    """``selfex fixed-mix``'s search for the fixed-mix row (at most ``--fixed-mix-evaluations``, each
    ``--intervals`` long, from starts jittered by ``--start-noise``), writing its outputs to ``--out``;
    returns the best mix's forces."""
    settings = fixed_mix.Settings(start_noise=args.start_noise, intervals=args.intervals,
                                  evaluations=args.fixed_mix_evaluations,
                                  min_evaluations=min(fixed_mix.MIN_EVALUATIONS, args.fixed_mix_evaluations),
                                  cache_dir=args.cache_dir)

    def search(executor: Executor, runs_dir: Path) -> Any:
        found = fixed_mix.search(physics, executor, runs_dir, settings)
        fixed_mix.write_outputs(args.out, found, settings.on(physics))
        return found["best"]["forces"]
    return search


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex reproduce`` (:func:`~selfex_marl.experiments.reproduce.study.reproduce`) and prints its tables."""
    check_start_noise_alone(args)
    settings = settings_from(
        reproduce.Settings, args,
        mix=None if args.fixed_mix is None else fixed_mix.read_best(args.fixed_mix, physics.n_units,
                                                                    "--fixed-mix")["forces"],
        find_mix=mix_search(args, physics) if args.fixed_mix_evaluations > 0 else None,
        extra=extra_rows(args.controller))  # every input checked before any work
    try:
        summary = reproduce.reproduce(args.out, physics, args.selfex_config, settings, executor_from(args),
                                      allow_version_mix=args.allow_version_mix)
    except KeyboardInterrupt as interrupt:
        print(f"{describe(interrupt)}: the runs finished so far are saved in {args.out / 'runs'}; "
              f"run the same command again to finish", file=sys.stderr)
        return exit_status(interrupt)
    print((args.out / "table2.md").read_text())
    print((args.out / "verdict.md").read_text())
    print(f"wrote {args.out}/table2.md, table2.csv, verdict.json, verdict.md, obstacles.md, figures, summary.json "
          f"({summary['wall_seconds']:.0f} s, {summary['runs_computed']} computed, {summary['runs_reused']} reused)")
    for error in summary["errors"]:
        print(f"error: {error}", file=sys.stderr)
    return 1 if summary["errors"] else 0
