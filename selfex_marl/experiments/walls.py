"""The paper's second claim over seeds (``selfex walls``): does SelfEx step back from walls?

"the creature ... is able to step back from walls" (Figure 6) was one run. Here the
default configuration and the search's best (``best.json``) each play long runs on
several seeds, beside each pattern (deterministic: one run), with the measures of
:mod:`~selfex_marl.experiments.obstacles`: visits to a wall, escapes (a visit that ends
before the run does), stuck intervals (at a wall with avgΔS below the threshold).

Writes ``walls.md`` (one row per run, then the mean per controller), ``walls.json``
and ``walls.png`` (each run's path in the arena, one panel per controller). Runs are
cached under ``runs/`` like every other command's.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments import figures
from selfex_marl.experiments.run_store import LONG, load_record, run_specs, RunSpec
from selfex_marl.experiments.tables import obstacle_stats
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.io import write_result, write_text

MEASURES = ("visits", "escapes", "stuck_intervals", "at_wall_intervals", "longest_stuck")


def plan(physics: CreatureConfig, configs: dict[str, SelfExConfig], seeds: Sequence[int], intervals: int,
         pre_experiment_key: str, code: str) -> dict[str, list[RunSpec]]:
    """The runs per controller label: each SelfEx config on every seed, each pattern once."""
    physics = replace(physics, max_intervals=intervals)
    runs = {label: [RunSpec(label, "selfex", seed, intervals, LONG, physics, config, pre_experiment_key, code)
                    for seed in seeds] for label, config in configs.items()}
    pattern_seeds = list(seeds) if physics.perturbation_probability > 0 else [0]
    for name in PATTERN_NAMES:
        runs[name] = [RunSpec(name, name, seed, intervals, LONG, physics, None, None, code) for seed in pattern_seeds]
    return runs


def run_path(runs_dir: Path, spec: RunSpec) -> Path:
    return runs_dir / f"walls-{spec.label}-seed{spec.seed}-{spec.key}.json"


def measure(executor: Executor, runs: dict[str, list[RunSpec]], runs_dir: Path, cache_dir: Path | None,
            on_done=None) -> dict[str, list[dict[str, Any]]]:
    """Runs what is not on disk yet; returns every record per label.

    Raises:
        RuntimeError: a run failed (the others are saved).
    """
    records = {path: load_record(path, spec.key) for specs in runs.values() for spec in specs
               if (path := run_path(runs_dir, spec))}
    todo = [(spec, run_path(runs_dir, spec)) for specs in runs.values() for spec in specs
            if records[run_path(runs_dir, spec)] is None]
    computed, errors = run_specs(executor, todo, cache_dir, on_done)
    if errors:
        raise RuntimeError(f"{len(errors)} run(s) failed, first: {errors[0]}")
    records.update(computed)
    return {label: [records[run_path(runs_dir, spec)] for spec in specs] for label, specs in runs.items()}


def summarise(records: dict[str, list[dict[str, Any]]], edge: float, threshold: float) -> dict[str, Any]:
    """Per run and per controller (mean over its runs) the obstacle measures."""
    per_run = {label: [obstacle_stats(r, edge, threshold) | {"seed": r["spec"]["seed"]} for r in runs]
               for label, runs in records.items()}
    means = {label: {m: float(np.mean([row[m] for row in rows])) for m in MEASURES} | {
        "runs": len(rows), "escape_rate": _rate(rows)} for label, rows in per_run.items()}
    return {"threshold": threshold, "per_run": per_run, "means": means}


def _rate(rows: list[dict[str, Any]]) -> float:
    visits = sum(r["visits"] for r in rows)
    return sum(r["escapes"] for r in rows) / visits if visits else float("nan")


def format_markdown(summary: dict[str, Any], intervals: int, header: Sequence[str]) -> str:
    """``walls.md``: the mean per controller, then every run."""
    lines = [
        "# Stepping back from walls, over seeds", "",
        f"Runs of {intervals} intervals from the arena's centre. *Visit*: a run of intervals at a wall "
        "(a unit touching it or within one edge); *escape*: a visit that ends before the run does; "
        f"*stuck*: at a wall with avgΔS < {summary['threshold']:g} edges; *escape rate*: escapes / visits. "
        "Patterns are deterministic: one run each.", "",
        *header, "",
        "| controller | runs | visits | escapes | escape rate | stuck intervals | at-wall intervals | longest stuck |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, m in summary["means"].items():
        rate = "—" if not np.isfinite(m["escape_rate"]) else f"{100 * m['escape_rate']:.0f} %"
        lines.append(f"| {label} | {m['runs']} | {m['visits']:.1f} | {m['escapes']:.1f} | {rate} "
                     f"| {m['stuck_intervals']:.1f} | {m['at_wall_intervals']:.1f} | {m['longest_stuck']:.1f} |")
    lines += ["", "## Every run", "",
              "| controller | seed | visits | escapes | stuck intervals | at-wall intervals | longest stuck | farthest |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for label, rows in summary["per_run"].items():
        for r in rows:
            lines.append(f"| {label} | {r['seed']} | {r['visits']} | {r['escapes']} | {r['stuck_intervals']} "
                         f"| {r['at_wall_intervals']} | {r['longest_stuck']} | {r['farthest']:.2f} |")
    return "\n".join(lines) + "\n"


def write(out: Path, records: dict[str, list[dict[str, Any]]], physics: CreatureConfig, intervals: int,
          threshold: float, header: Sequence[str]) -> dict[str, Any]:
    """Writes ``walls.md``, ``walls.json`` and ``walls.png``; returns the summary."""
    summary = summarise(records, physics.cube_edge, threshold)
    write_text(out / "walls.md", format_markdown(summary, intervals, header))
    write_result(out / "walls.json", summary, physics)
    figures.paths_by_controller(out / "walls.png", records, physics.arena_side, physics.cube_edge)
    return summary
