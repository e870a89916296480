"""``selfex calibrate``: searches the physics constants so the patterns match Table 2's avgΔS."""

from __future__ import annotations

import argparse
import sys
from contextlib import nullcontext
from pathlib import Path

import optuna

from selfex_marl.cli.arguments import add_command, add_executor_arguments, executor_from, positive_int
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.calibration import (
    DEFAULT_STORAGE,
    DEFAULT_STUDY_NAME,
    best_report,
    format_report,
    run_study,
)
from selfex_marl.runtime.io import ensure_writable, write_json


def _sqlite_path(storage: str) -> Path | None:
    """Returns the file of an ``sqlite:///`` URL (``None`` for other storages or memory)."""
    prefix = "sqlite:///"
    if not storage.startswith(prefix):
        return None
    path = storage[len(prefix):].split("?", 1)[0]
    if not path or path == ":memory:":
        return None
    return Path(path)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``calibrate`` command."""
    parser = add_command(
        subparsers, "calibrate", summary="search the physics constants so the patterns match Table 2's avgΔS",
        description="Searches the physics constants with optuna so that the five patterns move the creature by "
                    "Table 2's avgΔS; resumable: rerun with the same --storage and --study-name to go on "
                    "(docs/calibration.md).",
        examples=["selfex calibrate --trials 50", "selfex calibrate --trials 0   # report the stored study"],
    )
    parser.add_argument("--trials", type=int, required=True,
                        help="trials to add to the study (0: report the stored study)")
    parser.add_argument("--storage", default=DEFAULT_STORAGE,
                        help="optuna storage URL; rerun with the same one to resume")
    parser.add_argument("--study-name", default=DEFAULT_STUDY_NAME,
                        help="study name inside the storage")
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per pattern")
    parser.add_argument("--seed", type=int, default=0, help="seeds the sampler and the environment")
    parser.add_argument("--json", metavar="PATH", help="write the best trial's report here")
    add_executor_arguments(parser)  # without --workers or --ray, the patterns run here one after another
    parser.set_defaults(handler=main)


def _print_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    params = ", ".join(f"{k}={v:.4g}" for k, v in trial.params.items())
    if "physics_error" in trial.user_attrs:
        outcome = f"physics error ({trial.user_attrs['physics_error']})"
    else:
        outcome = f"error {trial.value:.5f}"
    print(f"trial {trial.number}: {params}: {outcome}; best {study.best_value:.5f}", flush=True)


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex calibrate``."""
    if args.trials < 0:
        raise ValueError(f"--trials must be >= 0, got {args.trials}")
    database = _sqlite_path(args.storage)
    if database is not None:
        ensure_writable(database, "--storage")
    if args.json:
        ensure_writable(args.json, "--json")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    executor = executor_from(args) if args.workers or args.ray else None
    with executor or nullcontext():  # an executor stops its workers on Ctrl-C
        study = run_study(
            args.trials, storage=args.storage, study_name=args.study_name, intervals=args.intervals,
            seed=args.seed, base=config, callbacks=[_print_trial], executor=executor,
        )
    try:
        report = best_report(study)
    except ValueError as exc:
        print(f"selfex calibrate: {exc}", file=sys.stderr)
        return 1
    report["storage"] = args.storage
    print()
    print(format_report(report))
    if args.json:
        write_json(args.json, report)
        print(f"wrote {args.json}")
    return 0
