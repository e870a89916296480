"""``selfex search``: the command line of :mod:`selfex_marl.experiments.search.study`."""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    check_distinct_outputs,
    executor_from,
    positive_int,
    seed_list,
)
from selfex_marl.cli.storage import open_storage, sqlite_path, study_lock
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.search import study as search
from selfex_marl.experiments.search import space as search_space
from selfex_marl.experiments.search.constrained import ReportSettings
from selfex_marl.experiments.common.run_store import prepare_out
from selfex_marl.experiments.fixed_mix.study import read_best
from selfex_marl.processes import describe, exit_status
from selfex_marl.runtime.io import exclusive_lock

DEFAULT_SEEDS = {"pareto": (0, 1, 2), "constrained": tuple(range(100, 105))}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``search`` command."""
    parser = add_command(
        subparsers, "search",
        description=search.__doc__,
        examples=["selfex search --objective constrained --trials 1000 --intervals 20 --out out/search --workers 2",
                  "selfex search --trials 200 --seeds 0,1,2 --holdout-seeds 10-19 --out out/pareto --workers 2",
                  "selfex search --trials 200 --out out/search --ray auto   # on a Ray cluster (docs/scaling.md)"],
    )
    parser.add_argument("--objective", choices=search_space.OBJECTIVES, default="pareto",
                        help="pareto: EnC_tot down and avgΔS up; constrained: --measure up under the headline's "
                             "EnC_tot <= 1.02 × the cheapest pattern's")
    parser.add_argument("--measure", choices=search_space.MEASURES, default="avg_delta_s",
                        help="constrained: the measure maximised")
    parser.add_argument("--trials", type=positive_int, required=True, help="completed trials wanted in the study")
    parser.add_argument("--seeds", type=seed_list, help="training seeds (pareto: 0,1,2; constrained: 100-104)")
    parser.add_argument("--holdout-seeds", type=seed_list, default="10-19", help="pareto: seeds of the front")
    parser.add_argument("--validation-seeds", type=seed_list, default="200-209", help="constrained: the pick's seeds")
    parser.add_argument("--test-seeds", type=seed_list, default="0-19", help="constrained: the report's seeds")
    parser.add_argument("--finalists", type=positive_int, default=10, help="constrained: trials run on validation")
    parser.add_argument("--report-intervals", type=positive_int, default=50,
                        help="constrained: intervals of the validation and test runs")
    parser.add_argument("--start-noise", type=float, default=None, metavar="SCALE",
                        help="the starts' jitter (reset_noise_scale; pareto: --physics's, constrained: 1)")
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per training run")
    parser.add_argument("--sampler-seed", type=int, default=0, help="seeds TPE")
    parser.add_argument("--storage", help="optuna storage URL (default sqlite:///DIR/study.db)")
    parser.add_argument("--upper-bound", type=Path, help="pareto: a fixed_mix.json (selfex fixed-mix), its best fixed mix found plotted beside the front")
    add_cache_dir(parser)
    parser.add_argument("--out", type=Path, required=True, help="output folder DIR")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex search``; every check (seeds, storage, --out, --upper-bound, the study) comes before the first trial."""
    seeds = args.seeds or DEFAULT_SEEDS[args.objective]
    if args.objective == "pareto" and set(seeds) & set(args.holdout_seeds):
        raise ValueError(f"--holdout-seeds must not repeat training seeds: {sorted(set(seeds) & set(args.holdout_seeds))}")
    report = ReportSettings(args.validation_seeds, args.test_seeds, args.report_intervals, args.finalists)
    if args.objective == "constrained":
        report.check(seeds)
    noise = args.start_noise if args.start_noise is not None else (1.0 if args.objective == "constrained" else None)
    if noise is not None:
        if not (math.isfinite(noise) and 0 <= noise <= 1):
            raise ValueError(f"--start-noise must be a number in [0, 1], got {noise}")
        physics = replace(physics, reset_noise_scale=noise)
    storage_url = args.storage or f"sqlite:///{(args.out / 'study.db').resolve()}"
    reports = search.REPORT_FILES[args.objective]
    check_distinct_outputs({"--storage": sqlite_path(storage_url),
                            **{f"--out's {name}": args.out / name for name in reports}})
    bound = None if args.upper_bound is None else read_best(args.upper_bound, physics.n_units, "--upper-bound")
    lane = search.Lane(args.objective, args.measure, tuple(seeds), tuple(args.holdout_seeds), args.intervals,
                       args.trials, args.sampler_seed, report, bound, args.cache_dir)
    prepare_out(args.out, args.allow_version_mix)
    storage = open_storage(storage_url)
    with (exclusive_lock(args.out / search.LOCK_FILE, f"--out {str(args.out)!r}"),
          study_lock(storage_url, search_space.study_name(args.objective))):
        executor = executor_from(args)  # a Ray address nobody answers at is refused here, before any work
        try:
            with executor:
                text = search.run(args.out, physics, lane, storage, storage_url, executor, args.allow_version_mix)
        except KeyboardInterrupt as interrupt:
            print(f"{describe(interrupt)}: finished trials are in {storage_url}, runs in {args.out / 'runs'}; "
                  f"the same command resumes", file=sys.stderr)
            return exit_status(interrupt)
    print(text)
    return 0
