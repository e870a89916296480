"""``selfex reproduce``: the command line of :mod:`selfex_marl.experiments.reproduce`."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from dataclasses import replace

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    executor_from,
    path_argument,
    positive_int,
)
from selfex_marl.cli.walls import read_best
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments import reproduce, upper_bound
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.experiments.reproduce import (
    LOCK_FILE,
    prepare_out,
    remove_stale,
    report,
    run_all,
)
from selfex_marl.experiments.reproduce_runs import (
    CODE_PATHS,
    Row,
    RunSpec,
    extra_rows,
    load_record,
    plan_runs,
)
from selfex_marl.processes import describe, exit_status
from selfex_marl.runtime.io import code_digest, exclusive_lock, write_result


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``reproduce`` command."""
    parser = add_command(
        subparsers, "reproduce",
        description=reproduce.__doc__,
        examples=["selfex reproduce --out out/reproduce", "selfex reproduce --out out/quick --runs 2 --intervals 10 "
                  "--long-intervals 20   # a few minutes"],
    )
    parser.add_argument("--runs", type=positive_int, default=20, help="starts × seeds 0..RUNS-1 of every row")
    parser.add_argument("--start-noise", type=float, default=1.0, metavar="SCALE",
                        help="the starts' jitter (CreatureConfig.reset_noise_scale): 1, the calibration's, each seed "
                             "its own start; 0, the paper's plain start for every seed")
    parser.add_argument("--best", type=Path, metavar="FILE",
                        help="a best.json of selfex search: its SelfEx constants get a row ('SelfEx-best')")
    parser.add_argument("--fixed-mix", type=Path, metavar="FILE",
                        help="an upper_bound.json of selfex upper-bound: its best mix gets a row, instead of "
                             "searching one here")
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per Table 2 run")
    parser.add_argument("--long-intervals", type=positive_int, default=190,
                        help="intervals of the long runs: Figure 6 and the walls")
    add_executor_arguments(parser)
    parser.add_argument("--stuck-threshold", type=float, default=0.05,
                        help="avgΔS (cube edges) below which an interval at a wall counts as stuck")
    parser.add_argument("--upper-bound-evaluations", type=int, default=120,
                        help="runs of the offline CMA-ES search (from the plain start) for Table 2's fixed-mix row, "
                             "unless --fixed-mix gives one (0 and no --fixed-mix: no row)")
    add_cache_dir(parser)
    parser.add_argument("--out", type=path_argument, required=True, help="output folder (created if missing)")
    parser.add_argument("--controller", metavar="NAME", action="append", default=[],
                        help="repeatable: an extra row for another controller (an entry point or "
                             "package.module:factory), run over the SelfEx seeds; see docs/controllers.md")
    parser.set_defaults(handler=main)


def validate(args: argparse.Namespace) -> None:
    """Checks the arguments before anything runs.

    Raises:
        ValueError: naming the first bad option.
    """
    if not (math.isfinite(args.stuck_threshold) and args.stuck_threshold >= 0):
        raise ValueError(f"--stuck-threshold must be a finite number >= 0, got {args.stuck_threshold}")
    if args.upper_bound_evaluations < 0:
        raise ValueError(f"--upper-bound-evaluations must be >= 0, got {args.upper_bound_evaluations}")
    if not (math.isfinite(args.start_noise) and 0 <= args.start_noise <= 1):
        raise ValueError(f"--start-noise must be a number in [0, 1], got {args.start_noise}")
    if any(name == "reset_noise_scale" for name, _ in args.physics):
        raise ValueError("reproduce sets the starts with --start-noise; drop --physics reset_noise_scale")


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex reproduce``, refusing an ``--out`` another reproduction is writing to.

    Raises:
        BlockingIOError: another ``selfex reproduce`` holds ``--out``'s lock.
    """
    validate(args)
    config = replace(config, reset_noise_scale=args.start_noise)
    extra = extra_rows(args.controller)
    args.best_config = None if args.best is None else read_best(args.best)
    args.mix = None if args.fixed_mix is None else upper_bound.read_best(args.fixed_mix, config.n_units,
                                                                        "--fixed-mix")["forces"]
    out: Path = args.out
    runs_dir = prepare_out(out, args.allow_version_mix)
    with exclusive_lock(out / LOCK_FILE, f"--out {str(out)!r}"):
        remove_stale(runs_dir)
        return _reproduce(args, config, out, runs_dir, extra)


def _reproduce(args: argparse.Namespace, config: CreatureConfig, out: Path, runs_dir: Path,
               extra: tuple[Row, ...]) -> int:
    started = time.perf_counter()
    selfex = args.selfex_config  # ``selfex --selfex FIELD=VALUE``
    pre = run_pre_experiment(config, selfex, cache_dir=args.cache_dir)
    print(f"pre-experiment: {'cached' if pre.from_cache else 'ran now'}, {pre.cache_path}")
    best = None
    if args.best_config is not None:
        best = (args.best_config, run_pre_experiment(config, args.best_config, cache_dir=args.cache_dir).key)
    executor = executor_from(args)
    records: dict[str, dict[str, Any]] = {}
    try:
        with executor:
            mix = args.mix
            if mix is None and args.upper_bound_evaluations > 0:  # searched from the plain start, as the paper's
                bound = upper_bound.search(replace(config, reset_noise_scale=0.0), executor, runs_dir,
                                           evaluations=args.upper_bound_evaluations, intervals=args.intervals,
                                           cache_dir=args.cache_dir)
                write_result(out / "upper_bound.json", bound, config)
                mix = bound["best"]["forces"]
            specs = plan_runs(config, selfex, args.runs, args.intervals, args.long_intervals, pre.key,
                              code_digest(CODE_PATHS), extra, best, mix)
            todo: list[tuple[RunSpec, Path]] = []
            for spec in specs:
                path = runs_dir / spec.file_name
                record = load_record(path, spec.key)
                if record is None:
                    todo.append((spec, path))
                else:
                    records[spec.file_name] = record
            reused = len(records)
            print(f"{len(specs)} runs: {reused} reused from {runs_dir}, {len(todo)} to compute on {executor.describe()}")
            for spec, _ in todo:
                print(f"computing {spec.file_name}")
            computed, errors = run_all(todo, executor, args.cache_dir, reused, len(specs))
    except KeyboardInterrupt as interrupt:
        print(f"{describe(interrupt)}: the runs finished so far are saved in {runs_dir}; "
              f"run the same command again to finish", file=sys.stderr)
        return exit_status(interrupt)
    records.update(computed)

    summary = report(out, config, selfex, args, specs, records, pre, extra)
    summary.update({
        "wall_seconds": round(time.perf_counter() - started, 1), "runs_reused": reused,
        "runs_computed": len(computed), "errors": errors,
    })
    write_result(out / "summary.json", summary, config, selfex)
    print((out / "table2.md").read_text())
    print((out / "verdict.md").read_text())
    print(f"wrote {out}/table2.md, table2.csv, verdict.json, verdict.md, obstacles.md, figures, summary.json "
          f"({summary['wall_seconds']:.0f} s, {len(computed)} computed, {reused} reused)")
    for error in errors:
        print(f"error: {error}", file=sys.stderr)
    return 1 if errors else 0
