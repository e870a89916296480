"""``selfex reproduce``: the command line of :mod:`selfex_marl.experiments.reproduce`."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from selfex_marl.cli.arguments import positive_int
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments import reproduce
from selfex_marl.experiments.pre_experiment import run_pre_experiment
from selfex_marl.experiments.reproduce import INTERRUPTED, prepare_out, report, run_all
from selfex_marl.experiments.reproduce_runs import CODE_PATHS, RunSpec, load_record, plan_runs
from selfex_marl.runtime.io import code_digest, write_json


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``reproduce`` command."""
    parser = subparsers.add_parser(
        "reproduce", help="the paper's experiments: Table 2, Figures 5-7, ablations, walls (resumable)",
        description=reproduce.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--runs", type=positive_int, default=10, help="SelfEx (and ablation) seeds 0..RUNS-1 (default 10)")
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per Table 2 run (default 50)")
    parser.add_argument("--long-intervals", type=positive_int, default=190,
                        help="intervals of the long runs: Figure 6 and the walls (default 190)")
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1,
                        help=f"worker processes (default all cores: {os.cpu_count()})")
    parser.add_argument("--stuck-threshold", type=float, default=0.05,
                        help="avgΔS (cube edges) below which an interval at a wall counts as stuck (default 0.05)")
    parser.add_argument("--cache-dir", type=Path, help="pre-experiment cache folder")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    parser.set_defaults(handler=main)


def validate(args: argparse.Namespace) -> None:
    """Checks the arguments before anything runs.

    Raises:
        ValueError: naming the first bad option.
    """
    if not (math.isfinite(args.stuck_threshold) and args.stuck_threshold >= 0):
        raise ValueError(f"--stuck-threshold must be a finite number >= 0, got {args.stuck_threshold}")


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex reproduce``."""
    validate(args)
    out: Path = args.out
    runs_dir = prepare_out(out)
    started = time.perf_counter()
    selfex = args.selfex_config  # ``selfex --selfex FIELD=VALUE``
    pre = run_pre_experiment(config, selfex, cache_dir=args.cache_dir)
    print(f"pre-experiment: {'cached' if pre.from_cache else 'ran now'}, {pre.cache_path}")

    specs = plan_runs(config, selfex, args.runs, args.intervals, args.long_intervals, pre.key, code_digest(CODE_PATHS))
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
    print(f"{len(specs)} runs: {reused} reused from {runs_dir}, {len(todo)} to compute "
          f"on {min(args.workers, max(1, len(todo)))} worker(s)")
    for spec, _ in todo:
        print(f"computing {spec.file_name}")
    try:
        computed, errors = run_all(todo, args.workers, args.cache_dir, reused, len(specs))
    except KeyboardInterrupt:
        finished = sum(1 for spec in specs if load_record(runs_dir / spec.file_name, spec.key) is not None)
        print(f"interrupted: {finished} of {len(specs)} runs are saved in {runs_dir}; "
              f"run the same command again to finish", file=sys.stderr)
        return INTERRUPTED
    records.update(computed)

    summary = report(out, config, selfex, args, specs, records, pre)
    summary.update({
        "wall_seconds": round(time.perf_counter() - started, 1), "runs_reused": reused,
        "runs_computed": len(computed), "errors": errors,
    })
    write_json(out / "summary.json", summary)
    print((out / "table2.md").read_text())
    print(f"wrote {out}/table2.md, table2.csv, obstacles.md, figures, summary.json "
          f"({summary['wall_seconds']:.0f} s, {len(computed)} computed, {reused} reused)")
    for error in errors:
        print(f"error: {error}", file=sys.stderr)
    return 1 if errors else 0
