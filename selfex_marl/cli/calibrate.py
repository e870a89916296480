"""``selfex calibrate``: searches the physics constants so the patterns match Table 2's avgΔS."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import optuna

from selfex_marl.cli.arguments import positive_int
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.calibration import (
    DEFAULT_CONDITIONS,
    DEFAULT_STORAGE,
    DEFAULT_STUDY_NAME,
    best_report,
    evaluate,
    format_evaluation,
    format_report,
    run_study,
    tau_text,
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
    parser = subparsers.add_parser(
        "calibrate", help="search the physics constants so the patterns match Table 2's avgΔS",
    )
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--trials", type=int,
                      help="trials to add to the study (0: report the stored study)")
    mode.add_argument("--evaluate", action="store_true",
                      help="score the current constants (defaults and --physics) instead of searching")
    parser.add_argument("--sensitivity", type=float, metavar="STEP",
                        help="with --evaluate: also each searched constant times 1 ± STEP (e.g. 0.05)")
    parser.add_argument("--vary", nargs="+", metavar="FIELD",
                        help="with --sensitivity: only these searched constants (default: all)")
    parser.add_argument("--storage", default=DEFAULT_STORAGE,
                        help=f"optuna storage URL; rerun with the same one to resume (default {DEFAULT_STORAGE})")
    parser.add_argument("--study-name", default=DEFAULT_STUDY_NAME,
                        help=f"study name inside the storage (default {DEFAULT_STUDY_NAME})")
    parser.add_argument("--intervals", type=positive_int, default=25, help="intervals per pattern (default 25)")
    parser.add_argument("--conditions", type=positive_int, default=DEFAULT_CONDITIONS,
                        help=f"starts each trial is scored over, the plain one first (default {DEFAULT_CONDITIONS})")
    parser.add_argument("--seed", type=int, default=0,
                        help="seeds the sampler, the jittered starts and the environment (default 0)")
    parser.add_argument("--json", metavar="PATH", help="write the report here")
    parser.set_defaults(handler=main)


def _print_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    params = ", ".join(f"{k}={v:.4g}" for k, v in trial.params.items())
    if "physics_error" in trial.user_attrs:
        outcome = f"physics error ({trial.user_attrs['physics_error']})"
    else:
        summary = trial.user_attrs["summary"]
        means = " ".join(f"{row['mean']:.3f}" for row in summary["patterns"].values())
        outcome = f"error {trial.value:.4f}, τ {tau_text(summary['kendall_tau'])}, avgΔS {means}"
    print(f"trial {trial.number}: {params}: {outcome}; best {study.best_value:.4f}", flush=True)


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex calibrate``."""
    if args.json:
        ensure_writable(args.json, "--json")
    if args.evaluate:
        report = evaluate(config, args.intervals, args.conditions, args.seed, args.sensitivity, args.vary)
        print(format_evaluation(report))
    else:
        if args.sensitivity is not None or args.vary:
            raise ValueError("--sensitivity and --vary need --evaluate")
        if args.trials < 0:
            raise ValueError(f"--trials must be >= 0, got {args.trials}")
        database = _sqlite_path(args.storage)
        if database is not None:
            ensure_writable(database, "--storage")
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        study = run_study(
            args.trials, storage=args.storage, study_name=args.study_name, intervals=args.intervals,
            seed=args.seed, base=config, callbacks=[_print_trial], conditions=args.conditions,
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
