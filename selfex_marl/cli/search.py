"""``selfex search``: the command line of :mod:`selfex_marl.experiments.search`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import optuna

from selfex_marl.agents.config import SelfExConfig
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
from selfex_marl.experiments import search
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.experiments.run_store import prepare_out
from selfex_marl.experiments.run_store import CODE_PATHS
from selfex_marl.experiments.search_report import write_report
from selfex_marl.experiments.upper_bound import read_best
from selfex_marl.processes import describe, exit_status
from selfex_marl.runtime.io import code_digest, exclusive_lock


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``search`` command."""
    parser = add_command(
        subparsers, "search",
        description=search.__doc__,
        examples=["selfex search --trials 200 --seeds 0,1,2 --holdout-seeds 10-19 --out out/search --workers 2",
                  "selfex search --trials 200 --out out/search --ray auto   # on a Ray cluster (docs/scaling.md)"],
    )
    parser.add_argument("--trials", type=positive_int, required=True, help="completed trials wanted in the study")
    parser.add_argument("--seeds", type=seed_list, default="0,1,2", help="training seeds")
    parser.add_argument("--holdout-seeds", type=seed_list, default="10-19",
                        help="held-out seeds for the Pareto front")
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per run")
    parser.add_argument("--sampler-seed", type=int, default=0, help="seeds TPE")
    parser.add_argument("--storage", help="optuna storage URL (default sqlite:///DIR/study.db)")
    parser.add_argument("--upper-bound", type=Path, help="an upper_bound.json (selfex upper-bound) to plot")
    add_cache_dir(parser)
    parser.add_argument("--out", type=Path, required=True, help="output folder DIR")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


REPORT_FILES = ("best.json", "pareto.csv", "front.png")
"""What ``search`` writes in ``--out`` besides ``runs/``."""
LOCK_FILE = ".search.lock"
"""Under ``--out``: held (``flock``) while a search writes there; a second one is refused."""


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex search``; every check (storage, --out, --upper-bound, the study) comes before the first trial."""
    if set(args.seeds) & set(args.holdout_seeds):
        raise ValueError(f"--holdout-seeds must not repeat training seeds: {sorted(set(args.seeds) & set(args.holdout_seeds))}")
    storage_url = args.storage or f"sqlite:///{(args.out / 'study.db').resolve()}"
    check_distinct_outputs({"--storage": sqlite_path(storage_url),
                            **{f"--out's {name}": args.out / name for name in REPORT_FILES}})
    bound = None if args.upper_bound is None else read_best(args.upper_bound, config.n_units, "--upper-bound")
    runs_dir = prepare_out(args.out, args.allow_version_mix)
    storage = open_storage(storage_url)
    with exclusive_lock(args.out / LOCK_FILE, f"--out {str(args.out)!r}"), study_lock(storage_url, search.STUDY_NAME):
        executor = executor_from(args)  # a Ray address nobody answers at is refused here, before any work
        try:
            with executor:
                pre = run_pre_experiment(config, SelfExConfig(), cache_dir=args.cache_dir)
                settings = search.Settings(config, tuple(args.seeds), tuple(args.holdout_seeds), args.intervals,
                                           pre.key, code_digest(CODE_PATHS))
                optuna.logging.set_verbosity(optuna.logging.WARNING)
                study = search.open_study(storage, settings, args.sampler_seed, args.allow_version_mix)
                print(f"search: {args.trials} trials x {len(settings.seeds)} seeds x {args.intervals} intervals on "
                      f"{executor.describe()}; study {storage_url}")
                added = search.optimise(study, settings, executor, runs_dir, args.trials, args.cache_dir)
                print(f"{added} trials completed now")
                report = write_report(args.out, study, settings, executor, runs_dir, args.cache_dir, bound)
        except KeyboardInterrupt as interrupt:
            print(f"{describe(interrupt)}: finished trials are in {storage_url}, runs in {runs_dir}; "
                  f"the same command resumes", file=sys.stderr)
            return exit_status(interrupt)
    print(report)
    return 0
