"""``selfex reproduce``: the command line of :mod:`selfex_marl.experiments.reproduce`."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    executor_from,
    path_argument,
    positive_int,
)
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
    parser.add_argument("--runs", type=positive_int, default=10, help="SelfEx (and ablation) seeds 0..RUNS-1")
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per Table 2 run")
    parser.add_argument("--long-intervals", type=positive_int, default=190,
                        help="intervals of the long runs: Figure 6 and the walls")
    add_executor_arguments(parser)
    parser.add_argument("--stuck-threshold", type=float, default=0.05,
                        help="avgΔS (cube edges) below which an interval at a wall counts as stuck")
    parser.add_argument("--upper-bound-evaluations", type=int, default=120,
                        help="runs of the offline CMA-ES search for Table 2's upper-bound row (0: no row)")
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


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex reproduce``, refusing an ``--out`` another reproduction is writing to.

    Raises:
        BlockingIOError: another ``selfex reproduce`` holds ``--out``'s lock.
    """
    validate(args)
    extra = extra_rows(args.controller)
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

    specs = plan_runs(config, selfex, args.runs, args.intervals, args.long_intervals, pre.key, code_digest(CODE_PATHS),
                      extra)
    records: dict[str, dict[str, Any]] = {}
    todo: list[tuple[RunSpec, Path]] = []
    for spec in specs:
        path = runs_dir / spec.file_name
        record = load_record(path, spec.key)
        if record is None:
            todo.append((spec, path))
        else:
            records[spec.file_name] = record
    reused = len(records)
    executor = executor_from(args)
    print(f"{len(specs)} runs: {reused} reused from {runs_dir}, {len(todo)} to compute on {executor.describe()}")
    for spec, _ in todo:
        print(f"computing {spec.file_name}")
    bound = None
    try:
        with executor:
            computed, errors = run_all(todo, executor, args.cache_dir, reused, len(specs))
            if args.upper_bound_evaluations > 0:
                bound = upper_bound.search(config, executor, runs_dir, evaluations=args.upper_bound_evaluations,
                                           intervals=args.intervals, cache_dir=args.cache_dir)
                write_result(out / "upper_bound.json", bound, config)
    except KeyboardInterrupt as interrupt:
        finished = sum(1 for spec in specs if load_record(runs_dir / spec.file_name, spec.key) is not None)
        print(f"{describe(interrupt)}: {finished} of {len(specs)} runs are saved in {runs_dir}; "
              f"run the same command again to finish", file=sys.stderr)
        return exit_status(interrupt)
    records.update(computed)

    summary = report(out, config, selfex, args, specs, records, pre, bound, runs_dir, extra)
    summary.update({
        "wall_seconds": round(time.perf_counter() - started, 1), "runs_reused": reused,
        "runs_computed": len(computed), "errors": errors,
    })
    write_result(out / "summary.json", summary, config, selfex)
    print((out / "table2.md").read_text())
    print(f"wrote {out}/table2.md, table2.csv, obstacles.md, figures, summary.json "
          f"({summary['wall_seconds']:.0f} s, {len(computed)} computed, {reused} reused)")
    for error in errors:
        print(f"error: {error}", file=sys.stderr)
    return 1 if errors else 0
