"""``selfex reproduce``: the paper's experiments (``docs/reproduction.md``) end to end, resumable.

What it runs (with ``--runs R``, ``--intervals T``, ``--long-intervals L``), every row over
the same R starts × seeds (seeds 0..R-1; with ``--start-noise`` above 0, the default, each
seed draws its own jittered start, the calibration's; ``--start-noise 0`` is the paper's
plain start, where the patterns are deterministic and run once):

* the five patterns, T intervals each;
* SelfEx with its default constants (Table 2, Figures 5 and 7), and with the constants of
  a ``best.json`` of ``selfex search`` (``--best FILE``);
* the best fixed mix found of Table 1's columns (``--fixed-mix`` a ``fixed_mix.json``, or
  ``selfex fixed-mix``'s offline search, which the command line hands in and this runs first,
  ``--fixed-mix-evaluations``, over the starts of seeds 100-104, apart from the rows' seeds);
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
once, here, before the pool starts (once for the default and the best constants when they
share it); workers read its cache. A run whose file exists and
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

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.common import figures
from selfex_marl.experiments.common import tables
from selfex_marl.experiments.common import verdict
from selfex_marl.experiments.common.starts import StartNoise
from selfex_marl.experiments.common.rows import BEST_ROW, PATTERN_ROWS, SELFEX_ROW, Row, plan_runs, varied
from selfex_marl.experiments.common.run_store import (
    CODE_PATHS,
    LONG,
    TABLE,
    RunSpec,
    prepare_out,
    remove_stale,
    run_all,
    split_cached,
)
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.io import code_digest, exclusive_lock, write_result, write_text
from selfex_marl.runtime.pre_experiment import PreExperimentConfig, cache_key, run_pre_experiment

LOG = logging.getLogger(__name__)

LOCK_FILE = ".reproduce.lock"
"""Under ``--out``: held (``flock``) while a reproduction writes there; a second one is refused."""


@dataclass(frozen=True)
class Settings(StartNoise):
    """What a reproduction runs: ``selfex reproduce``'s options (each field's docstring, first
    paragraph, is its ``--help``); the starts' jitter is ``start_noise``
    (:class:`~selfex_marl.experiments.common.starts.StartNoise`), the physics' ``reset_noise_scale``.

    Raises:
        ValueError: naming the first setting out of range.
    """

    runs: int = 20
    """Starts × seeds 0..RUNS-1 of every row."""
    intervals: int = 50
    """Intervals per Table 2 run."""
    long_intervals: int = 190
    """Intervals of the long runs: Figure 6 and the walls."""
    stuck_threshold: float = 0.05
    """avgΔS (cube edges) below which an interval at a wall counts as stuck."""
    best: SelfExConfig | None = None
    """A best.json of selfex search: its SelfEx constants get a row ('SelfEx-best').

    The field holds those constants (None: no such row)."""
    mix: Any = None
    """The (n, 2, 3) forces of the fixed-mix row, if given instead of searched."""
    find_mix: Callable[[Executor, Path], Any] | None = None
    """When ``mix`` is None: the search for the fixed-mix row's forces, run on the reproduction's
    executor and run folder (the command line hands in ``selfex fixed-mix``'s; None: no row)."""
    extra: tuple[Row, ...] = ()
    """Rows of other controllers."""
    cache_dir: Path | None = None
    """The pre-experiment's cache folder (None: the default)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("runs", "intervals", "long_intervals"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an int >= 1, got {getattr(self, name)!r}")
        if not (math.isfinite(self.stuck_threshold) and self.stuck_threshold >= 0):
            raise ValueError(f"--stuck-threshold must be a finite number >= 0, got {self.stuck_threshold}")


def best_pre_experiment(physics: CreatureConfig, settings: Settings, key: str) -> str:
    """The pre-experiment key of ``settings.best``: the default constants' ``key`` when it is the
    same pre-experiment (prepared once), else its own, prepared here."""
    if cache_key(physics, PreExperimentConfig(), settings.best) == key:
        return key
    return run_pre_experiment(physics, settings.best, cache_dir=settings.cache_dir).key


def reproduce(out: Path, physics: CreatureConfig, selfex: SelfExConfig, settings: Settings, executor: Executor,
              *, allow_version_mix: bool = False) -> dict[str, Any]:
    """Runs (or reuses) every run of the reproduction under ``out`` and writes its tables,
    verdict, figures and ``summary.json``; returns the summary (its ``"errors"``: one line
    per run that raised; the others are kept).

    Raises:
        BlockingIOError: another reproduction holds ``out``'s lock.
        VersionMismatch: ``out`` was made with other versions (unless ``allow_version_mix``).
        KeyboardInterrupt: after stopping the executor; every run finished before is on disk.
    """
    started = time.perf_counter()
    physics = settings.on(physics)
    runs_dir = prepare_out(out, allow_version_mix)
    with exclusive_lock(out / LOCK_FILE, f"--out {str(out)!r}"):
        remove_stale(runs_dir)
        pre = run_pre_experiment(physics, selfex, cache_dir=settings.cache_dir)
        LOG.info("pre-experiment: %s, %s", "cached" if pre.from_cache else "ran now", pre.cache_path)
        best = None if settings.best is None else (settings.best, best_pre_experiment(physics, settings, pre.key))
        with executor:
            mix = settings.mix
            if mix is None and settings.find_mix is not None:
                LOG.info("no fixed mix given: searching one first")
                mix = settings.find_mix(executor, runs_dir)
            specs = plan_runs(physics, selfex, settings.runs, settings.intervals, settings.long_intervals, pre.key,
                              code_digest(CODE_PATHS), settings.extra, best, mix)
            records, todo = split_cached(specs, runs_dir)
            reused = len(records)
            LOG.info("%d runs: %d reused from %s, %d to compute on %s", len(specs), reused, runs_dir, len(todo),
                     executor.describe())
            for spec, _ in todo:
                LOG.info("computing %s", spec.file_name)
            computed, errors = run_all(todo, executor, settings.cache_dir, reused, len(specs), "reproduce")
        records.update(computed)
        summary = report(out, physics, selfex, settings, executor.describe(), specs, records, pre)
        summary.update({"wall_seconds": round(time.perf_counter() - started, 1), "runs_reused": reused,
                        "runs_computed": len(computed), "errors": errors})
        write_result(out / "summary.json", summary, physics, selfex)
        return summary


def report(out: Path, physics: CreatureConfig, selfex: SelfExConfig, settings: Settings, where: str,
           specs: list[RunSpec], records: dict[str, dict[str, Any]], pre: Any) -> dict[str, Any]:
    """Writes the tables, the verdict and the figures from the records; returns the summary
    (without timings). ``where``: the executor the runs ran on."""
    edge = physics.cube_edge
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
    start = (f"jittered, noise scale {physics.reset_noise_scale:g}: each seed its own start"
             if physics.reset_noise_scale > 0 else "the paper's plain start, the same for every seed")
    described = {
        "runs": f"{settings.runs} seeds (0..{settings.runs - 1}) for every row"
        if varied(physics) else f"{settings.runs} SelfEx seeds (0..{settings.runs - 1}), patterns and fixed mix once each "
                               "(deterministic)",
        "starts": start,
        "intervals": f"{settings.intervals} per Table 2 run, {settings.long_intervals} per long run",
        "pre-experiment cache": pre.cache_path.name,
        "SelfExConfig": ", ".join(f"`{k}={v}`" for k, v in asdict(selfex).items()),
    }
    header = tables.header_lines(physics, described)
    stats = tables.build_tables(by_label, edge, settings.extra)
    tables.write_table2(out, stats, header)
    measures = {label: tables.run_measures(runs, edge) for label, runs in by_label.items()}
    judged = verdict.verdict(measures, [SELFEX_ROW.label, BEST_ROW.label], [row.label for row in PATTERN_ROWS])
    write_result(out / "verdict.json", {**judged, "settings": described}, physics, selfex)
    write_text(out / "verdict.md", verdict.format_verdict(judged))

    long_order = [SELFEX_ROW.label, *(row.label for row in PATTERN_ROWS)]
    obstacle_rows = [tables.obstacle_stats(long_runs[label], edge, settings.stuck_threshold)
                     for label in long_order if label in long_runs]
    write_text(out / "obstacles.md",
                      tables.format_obstacles(obstacle_rows, settings.stuck_threshold, physics.arena_side, header))

    written = []
    selfex_runs = by_label.get(SELFEX_ROW.label, [])
    patterns = {row.label: by_label[row.label][0] for row in PATTERN_ROWS if by_label.get(row.label)}
    if selfex_runs and patterns:
        written.append(figures.figure5(out / "figure5.png", patterns, selfex_runs[0], edge).name)
        written.append(figures.figure7(out / "figure7.png", selfex_runs, patterns).name)
    if SELFEX_ROW.label in long_runs:
        written.append(figures.figure6(out / "figure6.png", long_runs[SELFEX_ROW.label], physics.arena_side, edge).name)
    if long_runs:
        written.append(figures.figure6_all(out / "figure6_all.png", [long_runs[label] for label in long_order
                                                                    if label in long_runs],
                                           physics.arena_side, edge).name)
    return {
        "physics": asdict(physics), "selfex": asdict(selfex),
        "settings": {"runs": settings.runs, "start_noise": physics.reset_noise_scale, "intervals": settings.intervals, "long_intervals": settings.long_intervals,
                     "executor": where, "stuck_threshold": settings.stuck_threshold},
        "pre_experiment": str(pre.cache_path),
        "table2": stats,
        "obstacles": [{k: v for k, v in row.items() if k != "flags"} for row in obstacle_rows],
        "obstacle_flags": {row["label"]: row["flags"] for row in obstacle_rows},
        "figures": written,
        "runs": {spec.file_name: spec.key for spec in specs},
        "compute_seconds": round(sum(r.get("wall_seconds", 0.0) for r in records.values()), 1),
        "verdict": judged["headline"],
    }
