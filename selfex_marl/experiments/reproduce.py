"""``selfex reproduce``: the paper's experiments (``docs/reproduction.md``) end to end, resumable.

What it runs (with ``--runs R``, ``--intervals T``, ``--long-intervals L``), every row over
the same R starts × seeds (seeds 0..R-1; with ``--start-noise`` above 0, the default, each
seed draws its own jittered start, the calibration's; ``--start-noise 0`` is the paper's
plain start, where the patterns are deterministic and run once):

* the five patterns, T intervals each;
* SelfEx with its default constants (Table 2, Figures 5 and 7), and with the constants of
  a ``best.json`` of ``selfex search`` (``--best FILE``);
* the best fixed mix of Table 1's columns (``--fixed-mix`` an ``upper_bound.json``, or the
  offline search run here, ``--upper-bound-evaluations``, from the plain start);
* three ablations the paper does not have: the internal network only (``k_ext=0``), the
  external network only (``k_int=0``), no mutation; each changes one SelfEx constant,
  and ``selfex --selfex FIELD=VALUE`` sets the others;
* one long SelfEx run (seed 0) and each pattern for L intervals (Figure 6, walls).

What it writes under ``--out DIR``: ``runs/*.json`` (one per run, written atomically
the moment it finishes), ``table2.md``/``table2.csv`` (each row's mean and 95 % bootstrap
interval), ``verdict.json``/``verdict.md`` (SelfEx against each pattern, and the headline
judged on intervals), ``obstacles.md``, ``figure5.png``, ``figure6.png``,
``figure6_all.png``, ``figure7.png``, ``summary.json``.

Runs go to a process pool (``--workers``, default all cores) or to Ray (``--ray
[ADDRESS]``, docs/scaling.md). The pre-experiment runs
once, here, before the pool starts; workers read its cache. A run whose file exists and
holds the same key (a digest of physics, SelfEx constants, seed, length, pre-experiment
and the sources that run it) is not run again, so an interrupted reproduction resumes
where it stopped; edit the simulation or SelfEx sources and the key changes, so those
runs are redone. Ctrl-C cancels what has not started, stops the workers, keeps every
finished run file, and exits with 130; SIGTERM does the same and exits with 143. A
second ``reproduce`` on the same ``--out`` while one runs is refused (a lock file,
``--out/.reproduce.lock``), instead of both computing every run. Workers die with the
main process, even when it is SIGKILLed.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from tqdm import tqdm

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments import figures, tables, verdict
from selfex_marl.experiments.reproduce_runs import (
    BEST_ROW,
    LONG,
    PATTERN_ROWS,
    SELFEX_ROW,
    TABLE,
    Row,
    RunSpec,
    run_specs,
    varied,
)
from selfex_marl.runtime.executor import Executor
from selfex_marl.provenance import check_versions, provenance, versions
from selfex_marl.runtime.io import ensure_writable, write_json, write_result, write_text

LOCK_FILE = ".reproduce.lock"
"""Under ``--out``: held (``flock``) while a reproduction writes there; a second one is refused."""


def prepare_out(out: Path, allow_version_mix: bool = False) -> Path:
    """Checks ``out`` can hold the results and was made with these versions; creates ``out/runs``.

    ``out/provenance.json`` records what made the folder's first run; a folder made with
    other versions of MuJoCo or numpy (or before versions were recorded, when it already
    holds runs) is refused, as its results would mix with these.

    Raises:
        OSError: ``out`` is a file or cannot be written.
        VersionMismatch: ``out`` was made with other versions (unless ``allow_version_mix``).
    """
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {str(out)!r} exists and is not a folder")
    ensure_writable(out / "summary.json", "--out")
    stamp = out / "provenance.json"
    runs = out / "runs"
    try:
        recorded = json.loads(stamp.read_text()).get("provenance")
    except FileNotFoundError:
        recorded = None if any(runs.glob("*.json")) else versions()
    except (OSError, ValueError, AttributeError):
        recorded = None
    check_versions(recorded, f"--out {str(out)!r}", allow_version_mix)
    runs.mkdir(exist_ok=True)
    ensure_writable(runs / ".probe.json", "--out")
    if not stamp.exists():
        write_json(stamp, {"provenance": provenance()})
    return runs


def remove_stale(runs: Path) -> None:
    """Removes the temporary files a worker stopped mid-write left (call it holding :data:`LOCK_FILE`)."""
    for stale in runs.glob(".*.tmp"):
        stale.unlink(missing_ok=True)


def run_all(todo: list[tuple[RunSpec, Path]], executor: Executor, cache_dir: Path | None, done: int,
            total: int) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Runs ``todo`` on ``executor`` with a progress bar; returns records by file name, and errors.

    Raises:
        KeyboardInterrupt: after stopping the executor; every run finished before is on disk.
    """
    if not todo:
        return {}, []
    bar = tqdm(total=total, initial=done, desc="reproduce", unit="run", file=sys.stderr, dynamic_ncols=True)

    def progress(spec: RunSpec, record: dict[str, Any] | None) -> None:
        if record is None:
            tqdm.write(f"run {spec.file_name} failed", file=sys.stderr)
        bar.update(1)

    try:
        records, errors = run_specs(executor, todo, cache_dir, progress)
    finally:
        bar.close()
    return {path.name: record for path, record in records.items()}, errors


def report(out: Path, config: CreatureConfig, selfex: SelfExConfig, args: Any,
           specs: list[RunSpec], records: dict[str, dict[str, Any]], pre: Any,
           extra: tuple[Row, ...] = ()) -> dict[str, Any]:
    """Writes the tables, the verdict and the figures from the records; returns the summary
    (without timings).

    ``extra``: the rows of other controllers (``selfex reproduce --controller NAME``).
    ``args`` holds the options ``runs``, ``intervals``, ``long_intervals``, ``workers`` and
    ``stuck_threshold`` (the ``selfex reproduce`` options).
    """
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
    start = (f"jittered, noise scale {config.reset_noise_scale:g}: each seed its own start"
             if config.reset_noise_scale > 0 else "the paper's plain start, the same for every seed")
    settings = {
        "runs": f"{args.runs} seeds (0..{args.runs - 1}) for every row"
        if varied(config) else f"{args.runs} SelfEx seeds (0..{args.runs - 1}), patterns and fixed mix once each "
                               "(deterministic)",
        "starts": start,
        "intervals": f"{args.intervals} per Table 2 run, {args.long_intervals} per long run",
        "pre-experiment cache": pre.cache_path.name,
        "SelfExConfig": ", ".join(f"`{k}={v}`" for k, v in asdict(selfex).items()),
    }
    header = tables.header_lines(config, settings)
    stats = tables.build_tables(by_label, edge, extra)
    tables.write_table2(out, stats, header)
    measures = {label: tables.run_measures(runs, edge) for label, runs in by_label.items()}
    judged = verdict.verdict(measures, [SELFEX_ROW.label, BEST_ROW.label], [row.label for row in PATTERN_ROWS])
    write_result(out / "verdict.json", {**judged, "settings": settings}, config, selfex)
    write_text(out / "verdict.md", verdict.format_verdict(judged))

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
        "settings": {"runs": args.runs, "start_noise": config.reset_noise_scale, "intervals": args.intervals, "long_intervals": args.long_intervals,
                     "workers": args.workers or os.cpu_count(), "ray": args.ray, "stuck_threshold": args.stuck_threshold},
        "pre_experiment": str(pre.cache_path),
        "table2": stats,
        "obstacles": [{k: v for k, v in row.items() if k != "flags"} for row in obstacle_rows],
        "obstacle_flags": {row["label"]: row["flags"] for row in obstacle_rows},
        "figures": written,
        "runs": {spec.file_name: spec.key for spec in specs},
        "compute_seconds": round(sum(r.get("wall_seconds", 0.0) for r in records.values()), 1),
        "verdict": judged["headline"],
    }
