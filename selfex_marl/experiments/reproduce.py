"""``selfex reproduce``: the paper's experiments (SPEC §5) end to end, resumable.

What it runs (with ``--runs R``, ``--intervals T``, ``--long-intervals L``):

* the five patterns for T intervals, once each: they are deterministic (the paper's
  footnote 2; with ``--physics perturbation_probability=...`` they run over R seeds);
* SelfEx over seeds 0..R-1, T intervals each (Table 2, Figures 5 and 7);
* three ablations the paper does not have, over the same seeds: the internal network
  only (``k_ext=0``), the external network only (``k_int=0``), no mutation; each
  changes one SelfEx constant, and ``selfex --selfex FIELD=VALUE`` sets the others;
* one long SelfEx run (seed 0) and each pattern for L intervals (Figure 6, walls).

What it writes under ``--out DIR``: ``runs/*.json`` (one per run, written atomically
the moment it finishes), ``table2.md``/``table2.csv``, ``obstacles.md``,
``figure5.png``, ``figure6.png``, ``figure6_all.png``, ``figure7.png``, ``summary.json``.

Runs go to a process pool (``--workers``, default all cores). The pre-experiment runs
once, here, before the pool starts; workers read its cache. A run whose file exists and
holds the same key (a digest of physics, SelfEx constants, seed, length, pre-experiment
and the sources that run it) is not run again, so an interrupted reproduction resumes
where it stopped; edit the simulation or SelfEx sources and the key changes, so those
runs are redone. Ctrl-C cancels what has not started, stops the workers, keeps every
finished run file, and exits with 130.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from tqdm import tqdm

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments import figures, tables
from selfex_marl.experiments.arguments import positive_int
from selfex_marl.experiments.io import (
    code_digest,
    ensure_writable,
    write_json,
    write_text,
)
from selfex_marl.experiments.pre_experiment import run_pre_experiment
from selfex_marl.experiments.reproduce_runs import (
    CODE_PATHS,
    LONG,
    PATTERN_ROWS,
    SELFEX_ROW,
    TABLE,
    RunSpec,
    execute_run,
    ignore_sigint,
    load_record,
    plan_runs,
)

INTERRUPTED = 130


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``reproduce`` command."""
    parser = subparsers.add_parser(
        "reproduce", help="the paper's experiments: Table 2, Figures 5-7, ablations, walls (resumable)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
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


def prepare_out(out: Path) -> Path:
    """Checks ``out`` can hold the results, creates ``out/runs``, removes stale temporary files.

    Raises:
        OSError: ``out`` is a file or cannot be written.
    """
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {str(out)!r} exists and is not a folder")
    ensure_writable(out / "summary.json", "--out")
    runs = out / "runs"
    runs.mkdir(exist_ok=True)
    ensure_writable(runs / ".probe.json", "--out")
    for stale in runs.glob(".*.tmp"):  # left by a worker stopped mid-write
        stale.unlink(missing_ok=True)
    return runs


def _stop_pool(pool: ProcessPoolExecutor, futures: dict[Future, RunSpec]) -> None:
    """Cancels what has not started and stops the workers; their unfinished runs are lost, none else."""
    for future in futures:
        future.cancel()
    # No public way to stop running workers before Python 3.14 (terminate_workers).
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(timeout=10)


def run_all(todo: list[tuple[RunSpec, Path]], workers: int, cache_dir: Path | None, done: int,
            total: int) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Runs ``todo`` over a process pool; returns records by file name, and errors.

    Raises:
        KeyboardInterrupt: after stopping the pool; every run finished before is on disk.
    """
    records: dict[str, dict[str, Any]] = {}
    errors: list[str] = []
    if not todo:
        return records, errors
    # Longest runs first: the pool finishes sooner when the big ones do not come last.
    todo = sorted(todo, key=lambda item: -item[0].intervals)
    bar = tqdm(total=total, initial=done, desc="reproduce", unit="run", file=sys.stderr, dynamic_ncols=True)
    pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=get_context("spawn"),
                               initializer=ignore_sigint)
    futures: dict[Future, RunSpec] = {}
    try:
        for spec, path in todo:
            futures[pool.submit(execute_run, spec, str(path), str(cache_dir) if cache_dir else None)] = spec
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                spec = futures[future]
                try:
                    records[spec.file_name] = future.result()
                except Exception as exc:  # one broken run must not lose the others
                    errors.append(f"{spec.file_name}: {type(exc).__name__}: {exc}")
                    tqdm.write(f"run {spec.file_name} failed: {exc}", file=sys.stderr)
                bar.update(1)
    except KeyboardInterrupt:
        _stop_pool(pool, futures)
        bar.close()
        raise
    pool.shutdown(wait=True)
    bar.close()
    return records, errors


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


def report(out: Path, config: CreatureConfig, selfex: SelfExConfig, args: argparse.Namespace,
           specs: list[RunSpec], records: dict[str, dict[str, Any]], pre: Any) -> dict[str, Any]:
    """Writes the tables and figures from the records; returns the summary (without timings)."""
    edge = config.cube_edge
    by_label: dict[str, list[dict[str, Any]]] = {}
    long_runs: dict[str, dict[str, Any]] = {}
    for spec in specs:
        record = records.get(spec.file_name)
        if record is None:
            continue
        if spec.length == TABLE:
            by_label.setdefault(spec.label, []).append(record)
        elif spec.length == LONG:
            long_runs[spec.label] = record
    settings = {
        "runs": f"{args.runs} SelfEx seeds (0..{args.runs - 1}), patterns once each (deterministic)"
        if config.perturbation_probability == 0 else f"{args.runs} seeds for every row",
        "intervals": f"{args.intervals} per Table 2 run, {args.long_intervals} per long run",
        "pre-experiment cache": pre.cache_path.name,
        "SelfExConfig": ", ".join(f"`{k}={v}`" for k, v in asdict(selfex).items()),
    }
    header = tables.header_lines(config, settings)
    stats = tables.build_tables(by_label, edge)
    tables.write_table2(out, stats, header)

    long_order = [SELFEX_ROW.label, *(row.label for row in PATTERN_ROWS)]
    obstacle_rows = [tables.obstacle_stats(long_runs[label], edge, args.stuck_threshold)
                     for label in long_order if label in long_runs]
    write_text(out / "obstacles.md",
                      tables.format_obstacles(obstacle_rows, args.stuck_threshold, config.arena_side, header))

    written = []
    selfex_runs = by_label.get(SELFEX_ROW.label, [])
    patterns = {row.label: by_label[row.label][0] for row in PATTERN_ROWS if by_label.get(row.label)}
    if selfex_runs and patterns:
        written.append(figures.figure5(out / "figure5.png", patterns, selfex_runs[0], edge).name)
        written.append(figures.figure7(out / "figure7.png", selfex_runs, patterns).name)
    if SELFEX_ROW.label in long_runs:
        written.append(figures.figure6(out / "figure6.png", long_runs[SELFEX_ROW.label], config.arena_side, edge).name)
    if long_runs:
        written.append(figures.figure6_all(out / "figure6_all.png", [long_runs[label] for label in long_order
                                                                    if label in long_runs],
                                           config.arena_side, edge).name)
    return {
        "physics": asdict(config), "selfex": asdict(selfex),
        "settings": {"runs": args.runs, "intervals": args.intervals, "long_intervals": args.long_intervals,
                     "workers": args.workers, "stuck_threshold": args.stuck_threshold},
        "pre_experiment": str(pre.cache_path),
        "table2": stats,
        "obstacles": [{k: v for k, v in row.items() if k != "flags"} for row in obstacle_rows],
        "obstacle_flags": {row["label"]: row["flags"] for row in obstacle_rows},
        "figures": written,
        "runs": {spec.file_name: spec.key for spec in specs},
        "compute_seconds": round(sum(r.get("wall_seconds", 0.0) for r in records.values()), 1),
    }
