"""``selfex search``: the command line of :mod:`selfex_marl.experiments.search.study`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    add_start_noise,
    check_distinct_outputs,
    executor_from,
    seed_list,
    seed_text,
)
from selfex_marl.cli.settings import Reads, add_settings, settings_from
from selfex_marl.cli.storage import open_storage, sqlite_path, study_lock
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.search import study as search
from selfex_marl.experiments.search import space as search_space
from selfex_marl.experiments.common.run_store import prepare_out
from selfex_marl.experiments.fixed_mix.study import read_best
from selfex_marl.processes import describe, exit_status
from selfex_marl.runtime.io import exclusive_lock

SEEDS = Reads(seed_list, seed_text)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``search`` command."""
    parser = add_command(
        subparsers, "search",
        description=search.__doc__,
        examples=["selfex search --objective constrained --trials 1000 --intervals 20 --out out/search --workers 2",
                  "selfex search --trials 200 --seeds 0,1,2 --holdout-seeds 10-19 --out out/pareto --workers 2",
                  "selfex search --trials 200 --out out/search --ray auto   # on a Ray cluster (docs/scaling.md)"],
    )
    add_settings(parser, search_space.Settings, {
        "objective": Reads(str, choices=search_space.OBJECTIVES), "measure": Reads(str, choices=search_space.MEASURES),
        "trials": Reads(int, required=True), "seeds": SEEDS, "holdout_seeds": SEEDS, "validation_seeds": SEEDS,
        "test_seeds": SEEDS, "finalists": Reads(int), "report_intervals": Reads(int)})
    add_start_noise(parser, search_space.Settings)
    add_settings(parser, search_space.Settings, {"intervals": Reads(int), "sampler_seed": Reads(int)})
    parser.add_argument("--storage", help="optuna storage URL (default sqlite:///DIR/study.db)")
    parser.add_argument("--upper-bound", type=Path, help="pareto: a fixed_mix.json (selfex fixed-mix), its best fixed mix found plotted beside the front")
    add_cache_dir(parser)
    parser.add_argument("--out", type=Path, required=True, help="output folder DIR")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex search`` (:func:`~selfex_marl.experiments.search.study.run`); every check (the
    settings, storage, --out, --upper-bound, the study) comes before the first trial."""
    bound = None if args.upper_bound is None else read_best(args.upper_bound, physics.n_units, "--upper-bound")
    settings = settings_from(search_space.Settings, args, upper_bound=bound)
    storage_url = args.storage or f"sqlite:///{(args.out / 'study.db').resolve()}"
    reports = search.REPORT_FILES[settings.objective]
    check_distinct_outputs({"--storage": sqlite_path(storage_url),
                            **{f"--out's {name}": args.out / name for name in reports}})
    prepare_out(args.out, args.allow_version_mix)
    storage = open_storage(storage_url)
    with (exclusive_lock(args.out / search.LOCK_FILE, f"--out {str(args.out)!r}"),
          study_lock(storage_url, search_space.study_name(settings.objective))):
        executor = executor_from(args)  # a Ray address nobody answers at is refused here, before any work
        try:
            with executor:
                text = search.run(args.out, physics, settings, storage, storage_url, executor, args.allow_version_mix)
        except KeyboardInterrupt as interrupt:
            print(f"{describe(interrupt)}: finished trials are in {storage_url}, runs in {args.out / 'runs'}; "
                  f"the same command resumes", file=sys.stderr)
            return exit_status(interrupt)
    print(text)
    return 0
