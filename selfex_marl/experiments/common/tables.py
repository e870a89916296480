"""Tables of ``selfex reproduce``: Table 2 beside the paper's, the ablations, the walls.

Inputs are the run records written by :mod:`selfex_marl.experiments.common.run_store`.
Lengths are reported in cube edges. Each row gives, per measure, the mean over its runs
and the 95 % percentile-bootstrap interval of that mean
(:func:`~selfex_marl.experiments.common.statistics.mean_interval`), and σ, the sample standard
deviation over runs (ddof = 1), beside the paper's σ.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.common import obstacles
from selfex_marl.experiments.common.statistics import mean_interval
from selfex_marl.runtime.io import write_text, write_with_sidecar
from selfex_marl.runtime.metrics import centre_travel
from selfex_marl.experiments.common.paper import TABLE_2, TABLE_2_SELFEX_STD
from selfex_marl.experiments.common.rows import ABLATION_ROWS, BEST_ROW, FIXED_MIX_ROW, PATTERN_ROWS, SELFEX_ROW, Row

MEASURES = ("energy", "avg_delta_s", "net_travel")
"""The per-run measures every row reports: EnC_tot, avgΔS and net travel, per interval."""

CSV_FIELDS = (
    "section", "label", "title", "runs", "intervals", "failures",
    *(f"{measure}_{part}" for measure in ("energy", "avg_delta_s", "net_travel") for part in ("mean", "low", "high", "std")),
    "at_wall_fraction",
    "alpha_mean", "beta_mean",
    "paper_energy", "paper_energy_std", "paper_avg_delta_s", "paper_avg_delta_s_std",
)


def centroid_xz(record: dict[str, Any]) -> np.ndarray:
    """The creature's centre (mean of its cubes) in the paper's XZ plane, per step (steps, 2)."""
    return np.asarray(record["unit_xz"], dtype=float).mean(axis=1)


def net_travel(record: dict[str, Any], edge: float) -> float:
    """:func:`centre_travel` of a run record."""
    return centre_travel(record["unit_xz"], record["result"]["intervals"], edge)


def at_wall_fraction(record: dict[str, Any]) -> float:
    """Share of the run's intervals spent at a wall (see :mod:`~selfex_marl.experiments.common.obstacles`)."""
    per_interval = record["result"]["per_interval"]["avg_delta_s"]
    if not per_interval:
        return math.nan
    walls = record["walls"]
    return obstacles.summarise(walls["contact"], walls["clearance"], per_interval, 0.0)["at_wall_intervals"] / len(
        per_interval)


def _number(value: float | None) -> float:
    """A measure read from a run file: ``null`` (undefined, e.g. no interval finished) is NaN."""
    return math.nan if value is None else float(value)


def run_measures(records: Sequence[dict[str, Any]], edge: float) -> dict[str, list[float]]:
    """Each run's EnC_tot, avgΔS and net travel (per interval, lengths in cube edges), by measure;
    runs where a measure is undefined (no interval finished) are left out of it."""
    values = {
        "energy": [_number(r["result"]["energy"]) for r in records],
        "avg_delta_s": [_number(r["result"]["avg_delta_s"]) / edge for r in records],
        "net_travel": [net_travel(r, edge) for r in records],
    }
    return {name: [v for v in column if math.isfinite(v)] for name, column in values.items()}


def _summary(values: Sequence[float]) -> dict[str, float]:
    """Mean, 95 % bootstrap interval of the mean and σ (ddof = 1; NaN with one run)."""
    if not values:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "std": math.nan}
    interval = mean_interval(values)
    std = float(np.std(values, ddof=1)) if len(values) > 1 else math.nan
    return {**interval.as_dict(), "std": std}


def row_stats(row: Row, records: Sequence[dict[str, Any]], edge: float) -> dict[str, Any]:
    """Mean, 95 % interval and σ over the runs of one row (per-run values are means over intervals)."""
    measures = run_measures(records, edge)
    failures = sum(1 for r in records if r["result"]["failure"] or r["result"]["physics_error"])
    paper = TABLE_2.get(row.label, {})
    paper_std = TABLE_2_SELFEX_STD if row is SELFEX_ROW else {}
    stats: dict[str, Any] = {
        "label": row.label, "title": row.title, "runs": len(records),
        "intervals": sorted({r["result"]["intervals"] for r in records}),
        "failures": failures,
    }
    for name in MEASURES:
        stats.update({f"{name}_{part}": value for part, value in _summary(measures[name]).items()})
    walls = [v for v in (at_wall_fraction(r) for r in records) if math.isfinite(v)]
    stats.update({
        "at_wall_fraction": float(np.mean(walls)) if walls else math.nan,
        "alpha_mean": float(np.mean([r["result"]["mutations"]["alpha"] for r in records])) if records else math.nan,
        "beta_mean": float(np.mean([r["result"]["mutations"]["beta"] for r in records])) if records else math.nan,
        "paper_energy": paper.get("energy", math.nan), "paper_energy_std": paper_std.get("energy", math.nan),
        "paper_avg_delta_s": paper.get("avg_delta_s", math.nan),
        "paper_avg_delta_s_std": paper_std.get("avg_delta_s", math.nan),
    })
    return stats


def _pm(mean: float, std: float, digits: int) -> str:
    if not math.isfinite(mean):
        return "—"
    if not math.isfinite(std):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def interval_cell(stats: dict[str, Any], measure: str, digits: int) -> str:
    """``mean [low, high]``, or the mean alone where the interval is a point (one run, or equal runs)."""
    mean, low, high = (stats[f"{measure}_{part}"] for part in ("mean", "low", "high"))
    if not math.isfinite(mean):
        return "—"
    if round(low, digits) == round(high, digits):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _percent(fraction: float) -> str:
    return "—" if not math.isfinite(fraction) else f"{100 * fraction:.0f} %"


def _runs_cell(stats: dict[str, Any]) -> str:
    cell = str(stats["runs"])
    if stats["failures"]:
        cell += f" ({stats['failures']} stopped early)"
    return cell


def header_lines(physics: CreatureConfig, settings: dict[str, Any]) -> list[str]:
    """The Markdown lines that say what produced a table: the physics and the run settings."""
    fields = ", ".join(f"`{k}={v}`" for k, v in asdict(physics).items() if k != "max_intervals")
    lines = [f"- {name}: {value}" for name, value in settings.items()]
    lines.append(f"- CreatureConfig: {fields}")
    return lines


def format_table2(stats: dict[str, Any], header: Sequence[str]) -> str:
    """Table 2 (patterns, SelfEx, the best searched SelfEx, the fixed mix) beside the paper's,
    then the ablations and any other controllers (``selfex reproduce --controller NAME``), as
    Markdown; every cell of ours is a mean and its 95 % interval."""
    selfex = stats["selfex"]
    lines = [
        "# Table 2, reproduced", "",
        "Per time interval, averaged over the creature: EnC_tot (energy summed over units) and avgΔS "
        "(ΔS averaged over units, cube edges). Each cell is the mean over the row's runs and, in "
        "brackets, the 95 % percentile-bootstrap interval of that mean (10 000 resamples); a single "
        "number is a row whose runs all agree. The paper's columns are its mean ± σ. "
        "*Net travel* is the creature centre's start-to-end distance per interval: progress "
        "without the wiggle that avgΔS also counts. *At wall*: share of intervals with a unit touching "
        "or within one edge of a wall (see obstacles.md); where it is large, the walls, not the "
        "controller, bound the measures.", "",
        *header, "",
        "## Patterns and SelfEx", "",
        "| MP | runs | EnC_tot | paper | avgΔS | paper | net travel | at wall |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    main_rows = [*stats["patterns"], selfex, *(s for s in (stats.get("best"), stats.get("fixed_mix")) if s)]
    for s in main_rows:
        lines.append(
            f"| {s['title']} | {_runs_cell(s)} | {interval_cell(s, 'energy', 2)} "
            f"| {_pm(s['paper_energy'], s['paper_energy_std'], 2)} "
            f"| {interval_cell(s, 'avg_delta_s', 3)} "
            f"| {_pm(s['paper_avg_delta_s'], s['paper_avg_delta_s_std'], 3)} "
            f"| {interval_cell(s, 'net_travel', 3)} | {_percent(s['at_wall_fraction'])} |"
        )
    lines += [
        "", "## Ablations (not in the paper)", "",
        "Same seeds and intervals as SelfEx above; α, β = mean mutations per run (whole creature).", "",
        "| variant | runs | EnC_tot | avgΔS | net travel | at wall | α | β |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in [selfex, *stats["ablations"]]:
        lines.append(
            f"| {s['title']} | {_runs_cell(s)} | {interval_cell(s, 'energy', 2)} "
            f"| {interval_cell(s, 'avg_delta_s', 3)} "
            f"| {interval_cell(s, 'net_travel', 3)} | {_percent(s['at_wall_fraction'])} "
            f"| {s['alpha_mean']:.1f} | {s['beta_mean']:.1f} |"
        )
    if stats.get("others"):
        lines += [
            "", "## Other controllers (not in the paper)", "",
            "Same creature, seeds and intervals as SelfEx above (`selfex reproduce --controller NAME`).", "",
            "| controller | runs | EnC_tot | avgΔS | net travel | at wall |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for s in [selfex, *stats["others"]]:
            lines.append(
                f"| {s['title']} | {_runs_cell(s)} | {interval_cell(s, 'energy', 2)} "
                f"| {interval_cell(s, 'avg_delta_s', 3)} "
                f"| {interval_cell(s, 'net_travel', 3)} | {_percent(s['at_wall_fraction'])} |"
            )
    return "\n".join(lines) + "\n"


def format_csv(sections: Sequence[tuple[str, Sequence[dict]]]) -> str:
    """All rows, one per line, with the paper's values where it has them (empty otherwise)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for section, rows in sections:
        for s in rows:
            cells = {"section": section}
            for name in CSV_FIELDS[1:]:
                value = s[name]
                if isinstance(value, list):
                    value = "/".join(str(v) for v in value)
                elif isinstance(value, float):
                    value = "" if not math.isfinite(value) else f"{value:.6g}"
                cells[name] = value
            writer.writerow(cells)
    return buffer.getvalue()


def build_tables(records: dict[str, list[dict[str, Any]]], edge: float, extra: Sequence[Row] = ()) -> dict[str, Any]:
    """Stats of every row, grouped as the tables show them (rows without records are empty;
    the best searched SelfEx and the fixed mix are None without records).

    ``extra`` are the rows of other controllers (``selfex reproduce --controller NAME``).
    """
    def optional(row: Row) -> dict[str, Any] | None:
        return row_stats(row, records[row.label], edge) if records.get(row.label) else None

    return {
        "patterns": [row_stats(row, records.get(row.label, []), edge) for row in PATTERN_ROWS],
        "selfex": row_stats(SELFEX_ROW, records.get(SELFEX_ROW.label, []), edge),
        "best": optional(BEST_ROW),
        "fixed_mix": optional(FIXED_MIX_ROW),
        "ablations": [row_stats(row, records.get(row.label, []), edge) for row in ABLATION_ROWS],
        "others": [row_stats(row, records.get(row.label, []), edge) for row in extra],
    }


def write_table2(out: Path, stats: dict[str, Any], header: Sequence[str]) -> tuple[Path, Path]:
    """Writes ``table2.md`` and ``table2.csv`` under ``out``; returns their paths."""
    md, table_csv = out / "table2.md", out / "table2.csv"
    main = [*stats["patterns"], stats["selfex"], *(s for s in (stats["best"], stats["fixed_mix"]) if s)]
    write_text(md, format_table2(stats, header))
    write_with_sidecar(table_csv, format_csv([
        ("table2", main), ("ablation", stats["ablations"]), ("other", stats["others"]),
    ]))
    return md, table_csv


def obstacle_stats(record: dict[str, Any], edge: float, threshold: float) -> dict[str, Any]:
    """Obstacle measures of one (long) run, plus how far it got; ``threshold`` in cube edges."""
    per_interval = [v / edge for v in record["result"]["per_interval"]["avg_delta_s"]]
    summary = obstacles.summarise(record["walls"]["contact"], record["walls"]["clearance"], per_interval, threshold)
    xz = centroid_xz(record)
    reached = np.linalg.norm(xz - xz[0], axis=1).max() / edge if len(xz) else math.nan
    return {
        "label": record["spec"]["label"], "intervals": len(per_interval), **summary,
        "net_travel": float(np.linalg.norm(xz[-1] - xz[0]) / edge), "farthest": float(reached),
        "stopped_early": record["result"]["failure"] or record["result"]["physics_error"],
    }


def format_obstacles(rows: Sequence[dict[str, Any]], threshold: float, arena_size: float, header: Sequence[str]) -> str:
    """The obstacle-avoidance table as Markdown."""
    lines = [
        "# Obstacle avoidance, measured", "",
        f"Long runs (SelfEx, seed 0, and each pattern) in a square arena of {arena_size:g} edges, "
        "starting at its centre. Steps are clock phases (two per interval), read at phase ends. "
        "A *contact step* ends with a unit touching a wall; an interval is *at the wall* when "
        "it has a contact step or a unit ends a step within one edge of a wall; *stuck* = at "
        f"the wall with avgΔS < {threshold:g} edges; a *visit* is a run of at-the-wall intervals, "
        "an *escape* a visit that ends before the run does (the creature stepped back). "
        "*Outside*: steps ending with a unit's centre past a wall's face (through or over it: "
        "a physics problem). *Farthest*: the creature centre's largest distance from its start (edges).", "",
        *header, "",
        "| run | intervals | contact steps | contact intervals | at-wall intervals | visits | escapes "
        "| stuck intervals | longest stuck | first contact | outside | net travel | farthest |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        first = "—" if r["first_contact_interval"] is None else str(r["first_contact_interval"])
        name = r["label"] + (" (stopped early)" if r["stopped_early"] else "")
        lines.append(
            f"| {name} | {r['intervals']} | {r['contact_steps']} | {r['contact_intervals']} "
            f"| {r['at_wall_intervals']} | {r['visits']} | {r['escapes']} | {r['stuck_intervals']} "
            f"| {r['longest_stuck']} | {first} | {r['outside_steps']} | {r['net_travel']:.2f} | {r['farthest']:.2f} |"
        )
    return "\n".join(lines) + "\n"
