"""``selfex calibrate``: searches the physics constants so the patterns match Table 2's avgΔS."""

from __future__ import annotations

import argparse
import sys
from contextlib import nullcontext
from typing import Any

import optuna

from selfex_marl.cli.arguments import (
    add_command,
    add_executor_arguments,
    check_distinct_outputs,
    executor_from,
    non_negative_int,
    path_argument,
)
from selfex_marl.cli.settings import Reads, add_settings, settings_from
from selfex_marl.cli.storage import open_storage, sqlite_path, study_lock
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.calibration import constants as calibration
from selfex_marl.experiments.calibration import family as physics_family
from selfex_marl.experiments.calibration import figures as physics_figures
from selfex_marl.experiments.calibration import knob_map as physics_map
from selfex_marl.experiments.calibration.constants import DEFAULT_STORAGE, DEFAULT_STUDY_NAME
from selfex_marl.experiments.calibration.report import (
    NoFiniteTrial,
    format_evaluation,
    format_family_report,
    format_report,
    tau_text,
)
from selfex_marl.runtime.io import ensure_writable, write_result


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``calibrate`` command."""
    parser = add_command(
        subparsers, "calibrate",
        description="Searches the physics with optuna so that the five patterns move the creature by "
                    "Table 2's avgΔS: the five calibrated constants (--space constants) or the whole physics "
                    "family, joint model and contacts included, with multi-fidelity pruning (--space family); "
                    "resumable: rerun with the same --storage and --study-name to go on (docs/calibration.md).",
        examples=["selfex calibrate --trials 50",
                  "selfex calibrate --space family --trials 1000 --workers 2 --storage sqlite:///family.db",
                  "selfex calibrate --trials 0   # report the stored study",
                  "selfex calibrate --evaluate --intervals 50 --conditions 20 --seed 1 --drawn-starts --workers 2",
                  "selfex calibrate --map --conditions 3 --intervals 25 --workers 2 --figure map.png"],
    )
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--trials", type=non_negative_int,
                      help="trials to add to the study (0: report the stored study)")
    mode.add_argument("--evaluate", action="store_true",
                      help="score the current constants (defaults and --physics) instead of searching")
    mode.add_argument("--map", action="store_true",
                      help="the knob map: each knob of the physics family, one at a time from the current "
                           "physics, and how it moves each pattern (--conditions starts x --intervals)")
    parser.add_argument("--sensitivity", type=float, metavar="STEP",
                        help="with --evaluate: also each searched constant times 1 ± STEP (e.g. 0.05)")
    parser.add_argument("--vary", nargs="+", metavar="FIELD",
                        help="with --sensitivity: only these searched constants (default: all)")
    parser.add_argument("--space", choices=("constants", "family"), default="constants",
                        help="what --trials searches: the five calibrated constants (default) or the whole "
                             "physics family (joint model, contacts, solver options and the constants)")
    add_settings(parser, physics_family.FamilySettings, {"rungs": Reads(_rungs, _rungs_text, "SxI,...")},
                 context="with --space family: ")
    parser.add_argument("--joints", type=_joints, metavar="NAME,...",
                        help="with --space family: search inside these joint models only ("
                             f"{', '.join(physics_family.JOINT_MODELS)}; default: all, one study across them)")
    parser.add_argument("--drawn-starts", action="store_true",
                        help="with --evaluate: every start drawn from --seed, none the plain one (starts a "
                             "search from the plain start and seed 0 never saw)")
    parser.add_argument("--storage", default=DEFAULT_STORAGE,
                        help="optuna storage URL; rerun with the same one to resume")
    parser.add_argument("--study-name",
                        help=f"study name inside the storage (default {DEFAULT_STUDY_NAME!r}, with --space family "
                             f"{physics_family.DEFAULT_STUDY_NAME!r})")
    add_settings(parser, calibration.Settings, {name: Reads(int) for name in ("intervals", "conditions", "seed")})
    parser.add_argument("--json", metavar="PATH", type=path_argument, help="write the report here")
    parser.add_argument("--figure", metavar="PNG", type=path_argument,
                        help="with --map: draw the map here; with --space family: the search (its convergence "
                             "and every candidate's fit against its order)")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def _rungs(text: str) -> tuple[physics_family.Rung, ...]:
    try:
        return physics_family.parse_rungs(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _rungs_text(rungs: tuple[physics_family.Rung, ...]) -> str:
    return ",".join(map(str, rungs))


def _joints(text: str) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(","))
    try:
        physics_family.FamilySettings(joints=names)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return names


def _print_family_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    reached = physics_family.trial_summary(trial)
    if "physics_error" in trial.user_attrs:
        outcome = f"physics error ({trial.user_attrs['physics_error']})"
    elif reached is None:
        outcome = trial.state.name.lower()
    else:
        rung, summary = reached
        means = " ".join(f"{row['mean']:.3f}" for row in summary["patterns"].values())
        state = "pruned after" if trial.state == optuna.trial.TrialState.PRUNED else "scored on"
        outcome = (f"{state} rung {rung}: largest error {summary['max_relative_error']:.0%}, "
                   f"τ {tau_text(summary['kendall_tau'])}, avgΔS {means}")
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = f"; best {min(t.value for t in complete):.3f}" if complete else ""
    print(f"trial {trial.number} ({trial.params.get('joint_model')}, {trial.user_attrs.get('seconds', 0):.0f} s): "
          f"{outcome}{best}", flush=True)


def _print_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    params = ", ".join(f"{k}={v:.4g}" for k, v in trial.params.items())
    if "physics_error" in trial.user_attrs:
        outcome = f"physics error ({trial.user_attrs['physics_error']})"
    else:
        summary = trial.user_attrs["summary"]
        means = " ".join(f"{row['mean']:.3f}" for row in summary["patterns"].values())
        outcome = f"error {trial.value:.4f}, τ {tau_text(summary['kendall_tau'])}, avgΔS {means}"
    print(f"trial {trial.number}: {params}: {outcome}; best {study.best_value:.4f}", flush=True)


def _write(args: argparse.Namespace, report: dict[str, Any], physics: CreatureConfig, draw: Any) -> None:
    """Writes ``--json`` and, with ``--figure``, ``draw(figure, report)``."""
    if args.json is not None:
        write_result(args.json, report, physics)
        print(f"wrote {args.json}")
    if args.figure is not None:
        draw(args.figure, report)
        print(f"wrote {args.figure}")


def _check_outputs(args: argparse.Namespace, database: Any = None) -> None:
    """Refuses, before anything runs, two outputs at one path or an output that cannot be written."""
    check_distinct_outputs({"--storage": database, "--json": args.json, "--figure": args.figure})
    for path, option in ((args.json, "--json"), (args.figure, "--figure")):
        if path is not None:
            ensure_writable(path, option)


def _map(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """``selfex calibrate --map``: :func:`~selfex_marl.experiments.calibration.knob_map.knob_map`, row by row."""
    _check_outputs(args)
    with _executor(args) as running:
        print(f"the knob map: {args.conditions} starts x {args.intervals} intervals, seed {args.seed}; each "
              "pattern's mean (change against the physics itself), τ, Type2 − Type4 and the common shift", flush=True)
        result = physics_map.knob_map(physics, args.conditions, args.intervals, args.seed, running,
                                      progress=lambda line: print(line, flush=True))
    print()
    print(physics_map.format_map(result))
    _write(args, result, physics, physics_figures.plot_knob_map)
    return 0


def _executor(args: argparse.Namespace) -> Any:
    """The executor ``--workers``/``--ray`` ask for; without either, the patterns run here one after another."""
    return executor_from(args) if args.workers or args.ray else nullcontext()


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex calibrate`` (:func:`~selfex_marl.experiments.calibration.constants.calibrate` or
    :func:`~selfex_marl.experiments.calibration.constants.evaluate`); every check (storage, paths,
    options) comes before the first trial."""
    if not args.evaluate and (args.sensitivity is not None or args.vary or args.drawn_starts):
        raise ValueError("--sensitivity, --vary and --drawn-starts need --evaluate")
    if args.joints and args.space != "family":
        raise ValueError("--joints needs --space family")
    if (args.evaluate or args.map) and args.space == "family":
        raise ValueError("--evaluate and --map take the physics as given (--physics); --space family is for --trials")
    if args.figure is not None and not (args.map or args.space == "family"):
        raise ValueError("--figure needs --map or --space family")
    if physics.engine != "mujoco" and (args.map or args.space == "family"):
        raise ValueError(f"--space family and --map are MuJoCo's physics family; with engine={physics.engine!r}, "
                         "--space constants (the default) searches that engine's own knobs")
    if args.map:
        return _map(args, physics)
    if args.study_name is None:
        args.study_name = physics_family.DEFAULT_STUDY_NAME if args.space == "family" else DEFAULT_STUDY_NAME
    settings = settings_from(calibration.Settings, args, plain=not args.drawn_starts)
    database = None if args.evaluate else sqlite_path(args.storage)
    _check_outputs(args, database)
    if args.evaluate:
        with _executor(args) as running:
            report = calibration.evaluate(physics, settings, running, sensitivity=args.sensitivity, vary=args.vary)
        print(format_evaluation(report))
    else:
        storage = open_storage(args.storage, must_hold=args.study_name if args.trials == 0 else None)
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        # a report (--trials 0) only reads; adding trials holds the study, so a second run is refused
        with study_lock(args.storage, args.study_name) if args.trials else nullcontext(), _executor(args) as running:
            if args.space == "family":
                family = settings_from(physics_family.FamilySettings, args,
                                       joints=args.joints or tuple(physics_family.JOINT_MODELS))
                study = physics_family.run_family_study(
                    args.trials, storage, physics, family, running, study_name=args.study_name,
                    callbacks=[_print_family_trial], holds_lock=bool(args.trials),
                    allow_version_mix=args.allow_version_mix)
                report = physics_family.family_report(study)
                report["storage"] = args.storage
                print()
                print(format_family_report(report))
                _write(args, report, physics, physics_figures.plot_family_search)
                return 0
            try:
                report = calibration.calibrate(
                    args.trials, storage, physics, settings, running, study_name=args.study_name,
                    callbacks=[_print_trial], holds_lock=bool(args.trials), allow_version_mix=args.allow_version_mix)
            except NoFiniteTrial as exc:
                print(f"selfex calibrate: {exc}", file=sys.stderr)
                return 1
        report["storage"] = args.storage
        print()
        print(format_report(report))
    if args.json is not None:
        write_result(args.json, report, physics)
        print(f"wrote {args.json}")
    return 0
