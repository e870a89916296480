"""The paper's second claim over seeds (``selfex walls``): does SelfEx step back from walls?

"the creature ... is able to step back from walls" (Figure 6) was one run. Here the
default configuration and the search's best (``best.json``) each play long runs on
several seeds, beside each pattern (deterministic from the plain start: one run), with
the measures of :mod:`~selfex_marl.experiments.common.obstacles`: visits to a wall, escapes (a
visit that ends before the run does), stuck intervals (at a wall with avgΔS below the
threshold).

Every number that compares controllers is a mean over a controller's runs with its 95 %
bootstrap interval (:mod:`~selfex_marl.experiments.common.statistics`); the escape rate
(escapes per visit) and the stuck share (stuck per at-wall interval) pool a controller's
runs, their intervals from resampling the runs.

Writes ``walls.md`` (per controller, then every run), ``walls.json`` (the settings, every
run's measures, per controller the means and intervals) and ``walls.png`` (each run's
path in the arena, one panel per controller). Runs are cached under ``runs/`` like every
other command's; :func:`rebuild` writes the report again from a ``walls.json``'s per-run
measures, without the runs or the physics.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Sequence

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig, settings_changes
from selfex_marl.experiments.common import figures
from selfex_marl.experiments.common.rows import varied
from selfex_marl.experiments.common.run_store import (
    CODE_PATHS,
    LONG,
    RunSpec,
    prepare_out,
    run_all,
    run_path,
    split_cached,
)
from selfex_marl.experiments.common.starts import check_seeds
from selfex_marl.experiments.common.statistics import mean_interval, ratio_interval
from selfex_marl.experiments.common.tables import header_lines, interval_cell, obstacle_stats
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.io import code_digest, write_result, write_text
from selfex_marl.runtime.pre_experiment import run_pre_experiment

LOG = logging.getLogger(__name__)

MEASURES = ("visits", "escapes", "stuck_intervals", "at_wall_intervals", "longest_stuck")
"""The per-run counts whose mean per controller the report gives."""
RATIOS = {"escape_rate": ("escapes", "visits"), "stuck_share": ("stuck_intervals", "at_wall_intervals")}
"""The pooled ratios per controller: (numerator, denominator) counts summed over its runs."""
DEFAULT_LABEL, BEST_LABEL = "SelfEx default", "SelfEx best"
_FLAGS = {"seeds": "--seeds", "intervals": "--intervals", "selfex": "--best, --selfex, --selfex-config",
          "physics": "--physics"}
"""Each recorded setting of ``walls.json`` and the options that set it."""


@dataclass(frozen=True)
class Settings:
    """What ``selfex walls`` runs: its options (each field's docstring, first paragraph, is its ``--help``).

    Raises:
        ValueError: naming the first setting out of range.
    """

    seeds: tuple[int, ...] = tuple(range(10, 20))
    """Seeds.

    The SelfEx seeds (and the patterns', when a seed changes their run)."""
    intervals: int = 190
    """Intervals per run."""
    stuck_threshold: float = 0.05
    """avgΔS (cube edges) below which an interval at a wall counts as stuck."""
    best: SelfExConfig | None = None
    """A best.json of selfex search: its constants run too, as 'SelfEx best'.

    The field holds those constants (None: no such row)."""
    cache_dir: Path | None = None
    """The pre-experiment's cache folder (None: the default; ``--cache-dir``, as every command's)."""

    def __post_init__(self) -> None:
        check_seeds("--seeds", self.seeds)
        if not isinstance(self.intervals, int) or self.intervals < 1:
            raise ValueError(f"--intervals must be an int >= 1, got {self.intervals!r}")
        if not (math.isfinite(self.stuck_threshold) and self.stuck_threshold >= 0):
            raise ValueError(f"--stuck-threshold must be a finite number >= 0, got {self.stuck_threshold}")

    def rows(self, selfex: SelfExConfig) -> dict[str, SelfExConfig]:
        """The SelfEx rows by label: ``selfex`` and, if given, the best constants."""
        return {DEFAULT_LABEL: selfex, **({BEST_LABEL: self.best} if self.best is not None else {})}

    def seeds_by_label(self, physics: CreatureConfig) -> dict[str, list[int]]:
        """The seeds each controller runs: every one for SelfEx, seed 0 alone for a pattern
        whose run no seed changes."""
        selfex_labels = [DEFAULT_LABEL, *([BEST_LABEL] if self.best is not None else [])]
        pattern_seeds = list(self.seeds) if varied(physics) else [0]
        return {**{label: list(self.seeds) for label in selfex_labels},
                **{name: pattern_seeds for name in PATTERN_NAMES}}

    def stored(self, physics: CreatureConfig, selfex: SelfExConfig) -> dict[str, Any]:
        """What ``walls.json`` records of the settings and the physics (a rebuild must match it)."""
        return {"seeds": list(self.seeds), "intervals": self.intervals,
                "selfex": {label: asdict(row_selfex) for label, row_selfex in self.rows(selfex).items()},
                "physics": asdict(replace(physics, max_intervals=self.intervals))}


def plan(physics: CreatureConfig, rows: dict[str, tuple[SelfExConfig, str]], settings: Settings,
         code: str) -> dict[str, list[RunSpec]]:
    """The runs per controller label; ``rows``: each SelfEx label's constants and pre-experiment key."""
    seeds = settings.seeds_by_label(physics)
    physics = replace(physics, max_intervals=settings.intervals)
    runs = {label: [RunSpec(label, "selfex", seed, settings.intervals, LONG, physics, row_selfex, key, code)
                    for seed in seeds[label]] for label, (row_selfex, key) in rows.items()}
    for name in PATTERN_NAMES:
        runs[name] = [RunSpec(name, name, seed, settings.intervals, LONG, physics, None, None, code)
                      for seed in seeds[name]]
    return runs


def measure(executor: Executor, runs: dict[str, list[RunSpec]], runs_dir: Path,
            cache_dir: Path | None) -> dict[str, list[dict[str, Any]]]:
    """Runs what is not on disk yet (a progress bar on stderr); returns every record per label.

    Raises:
        RuntimeError: a run failed (the others are saved).
        KeyboardInterrupt: after stopping the executor; every run finished before is on disk.
    """
    records, todo = split_cached((spec for specs in runs.values() for spec in specs), runs_dir)
    total = sum(len(specs) for specs in runs.values())
    LOG.info("walls: %d runs: %d reused from %s, %d to compute on %s", total, len(records), runs_dir, len(todo),
             executor.describe())
    computed, errors = run_all(todo, executor, cache_dir, len(records), total, "walls")
    if errors:
        raise RuntimeError(f"{len(errors)} run(s) failed, first: {errors[0]}")
    records.update(computed)
    return {label: [records[run_path(runs_dir, spec).name] for spec in specs] for label, specs in runs.items()}


def walls(out: Path, physics: CreatureConfig, selfex: SelfExConfig, settings: Settings, executor: Executor,
          *, allow_version_mix: bool = False) -> dict[str, Any]:
    """Runs (or reuses) every run under ``out/runs`` and writes the report; returns its summary.

    Raises:
        VersionMismatch: ``out`` was made with other versions (unless ``allow_version_mix``).
        RuntimeError: a run failed (the others are saved).
        KeyboardInterrupt: after stopping the executor; every run finished before is on disk.
    """
    runs_dir = prepare_out(out, allow_version_mix)
    rows = {label: (row_selfex, run_pre_experiment(physics, row_selfex, cache_dir=settings.cache_dir).key)
            for label, row_selfex in settings.rows(selfex).items()}
    runs = plan(physics, rows, settings, code_digest(CODE_PATHS))
    with executor:
        records = measure(executor, runs, runs_dir, settings.cache_dir)
    per_run = {label: [obstacle_stats(r, physics.cube_edge, settings.stuck_threshold) | {"seed": r["spec"]["seed"]}
                       for r in label_records] for label, label_records in records.items()}
    summary = _write(out, summarise(per_run, settings.stuck_threshold), physics, selfex, settings)
    figures.paths_by_controller(out / "walls.png", records, physics.arena_side, physics.cube_edge)
    return summary


def rebuild(out: Path, physics: CreatureConfig, selfex: SelfExConfig, settings: Settings) -> dict[str, Any]:
    """Writes ``walls.md`` and ``walls.json`` again from the per-run measures in ``out/walls.json``
    (``walls.png`` needs the runs' paths and is left as it is); returns the summary.

    The new ``walls.json`` keeps the provenance of the file its runs were measured in, as
    ``runs_provenance``.

    Raises:
        ValueError: the file cannot be read or holds no per-run measures, or other runs,
            settings or physics than these (named).
    """
    path = out / "walls.json"
    try:
        stored = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"{str(path)!r} cannot be read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ValueError(f"{str(path)!r} is not JSON: {exc}") from None
    if not isinstance(stored, dict) or not isinstance(stored.get("per_run"), dict):
        raise ValueError(f"{str(path)!r} is not a walls.json: no per-run measures")
    if stored.get("threshold") != settings.stuck_threshold:
        raise ValueError(f"{str(path)!r} counted stuck intervals below {stored.get('threshold')} edges, not "
                         f"--stuck-threshold {settings.stuck_threshold:g}; that needs the runs")
    expected = settings.stored(physics, selfex)
    if "settings" in stored:
        changed = settings_changes(stored["settings"], expected, config="physics")
        differs = [f"{name} ({flags})" for name, flags in _FLAGS.items() if name in changed]
        if differs:
            raise ValueError(f"{str(path)!r} was made with other {', '.join(differs)}")
    seeds = {label: [row.get("seed") for row in rows] for label, rows in stored["per_run"].items()}
    if seeds != settings.seeds_by_label(physics):
        raise ValueError(f"{str(path)!r} holds the runs {seeds}, not {settings.seeds_by_label(physics)} "
                         "(check --seeds, --best and --physics)")
    short = [f"{label} seed {row['seed']}" for label, rows in stored["per_run"].items() for row in rows
             if row["intervals"] != settings.intervals and not row["stopped_early"]]
    if short:
        raise ValueError(f"{str(path)!r} holds runs of other lengths than --intervals {settings.intervals}: {short}")
    return _write(out, summarise(stored["per_run"], settings.stuck_threshold), physics, selfex, settings,
                  runs_provenance=stored.get("runs_provenance", stored.get("provenance")))


def summarise(per_run: dict[str, list[dict[str, Any]]], threshold: float) -> dict[str, Any]:
    """Per controller the mean of each measure over its runs and its 95 % interval, and the pooled
    ratios (None where the denominator is 0 in every run)."""
    means = {}
    for label, rows in per_run.items():
        row: dict[str, Any] = {"runs": len(rows)}
        row.update({m: mean_interval([r[m] for r in rows]).as_dict() for m in MEASURES})
        for name, (top, bottom) in RATIOS.items():
            try:
                row[name] = ratio_interval([r[top] for r in rows], [r[bottom] for r in rows]).as_dict()
            except ValueError:  # no visit (no at-wall interval) in any run: undefined
                row[name] = None
        means[label] = row
    return {"threshold": threshold, "per_run": per_run, "means": means}


def _cell(values: dict[str, float] | None, digits: int, scale: float = 1.0) -> str:
    """``mean [low, high]`` times ``scale`` (the mean alone for a point, — for None)."""
    if values is None:
        return "—"
    return interval_cell({f"v_{part}": scale * values[part] for part in ("mean", "low", "high")}, "v", digits)


def format_markdown(summary: dict[str, Any], intervals: int, header: Sequence[str], single: bool) -> str:
    """``walls.md``: per controller the means with their intervals, then every run.

    Args:
        single: the patterns ran once (no seed changes their run).
    """
    lines = [
        "# Stepping back from walls, over seeds", "",
        f"Runs of {intervals} intervals from the arena's centre. *Visit*: a run of intervals at a wall "
        "(a unit touching it or within one edge); *escape*: a visit that ends before the run does; "
        f"*stuck*: at a wall with avgΔS < {summary['threshold']:g} edges. Each cell is the mean over a "
        "controller's runs and its 95 % bootstrap interval (the runs resampled; the mean alone where "
        "the interval is a point: one run, or runs that agree). *Escape rate*: escapes / visits, and "
        "*stuck share*: stuck / at-wall intervals, each summed over the controller's runs (— : no visit)."
        + (" Patterns are deterministic: one run each." if single else ""), "",
        *header, "",
        "| controller | runs | visits | escapes | escape rate, % | stuck intervals | at-wall intervals "
        "| stuck share, % | longest stuck |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, m in summary["means"].items():
        lines.append(f"| {label} | {m['runs']} | {_cell(m['visits'], 1)} | {_cell(m['escapes'], 1)} "
                     f"| {_cell(m['escape_rate'], 0, 100)} | {_cell(m['stuck_intervals'], 1)} "
                     f"| {_cell(m['at_wall_intervals'], 1)} | {_cell(m['stuck_share'], 0, 100)} "
                     f"| {_cell(m['longest_stuck'], 1)} |")
    lines += ["", "## Every run", "",
              "| controller | seed | visits | escapes | stuck intervals | at-wall intervals | longest stuck | farthest |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for label, rows in summary["per_run"].items():
        for r in rows:
            lines.append(f"| {label} | {r['seed']} | {r['visits']} | {r['escapes']} | {r['stuck_intervals']} "
                         f"| {r['at_wall_intervals']} | {r['longest_stuck']} | {r['farthest']:.2f} |")
    return "\n".join(lines) + "\n"


def changed_fields(selfex: SelfExConfig) -> dict[str, object]:
    """The fields of ``selfex`` that differ from the defaults."""
    default = SelfExConfig()
    return {f: getattr(selfex, f) for f in selfex.__dataclass_fields__ if getattr(selfex, f) != getattr(default, f)}


def _write(out: Path, summary: dict[str, Any], physics: CreatureConfig, selfex: SelfExConfig, settings: Settings,
           runs_provenance: dict[str, Any] | None = None) -> dict[str, Any]:
    """Writes ``walls.md`` and ``walls.json``; returns what ``walls.json`` holds, less its provenance."""
    rows = settings.rows(selfex)
    described = {"seeds": ", ".join(map(str, settings.seeds)), "intervals": settings.intervals,
                 **{f"{label} SelfExConfig": ", ".join(f"`{k}={v}`" for k, v in changed_fields(row_selfex).items())
                    for label, row_selfex in rows.items()}}
    if runs_provenance is not None:
        commit = str((runs_provenance.get("git") or {}).get("commit", "unknown"))[:10]
        described["runs measured at"] = (f"commit {commit}, MuJoCo {runs_provenance.get('mujoco', 'unknown')} "
                                         "(this report rebuilt from their per-run measures)")
    single = not varied(physics)
    write_text(out / "walls.md", format_markdown(summary, settings.intervals, header_lines(physics, described),
                                                 single))
    result = {"settings": settings.stored(physics, selfex), **summary,
              **({"runs_provenance": runs_provenance} if runs_provenance is not None else {})}
    write_result(out / "walls.json", result, physics, *rows.values())
    return result
