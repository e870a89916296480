"""The constrained search's report (``selfex search --objective constrained``): pick on validation, report on test.

Three sets of seeds (each seed its own start), kept apart (``Settings.relations``):

* **training** (``--seeds``): every trial's score, the mean avgΔS (or net travel) under
  mean EnC_tot <= 1.02 × the cheapest pattern's on the same seeds (:func:`energy_limit`);
* **validation** (``--validation-seeds``): the ``--finalists`` best feasible trials (with
  distinct training runs) and the
  default configuration run again; the pick is the feasible one with the largest mean
  (:func:`pick`), or, when none is feasible there, the one with the smallest excess energy;
* **test** (``--test-seeds``): the pick, the default and the patterns, reported as means
  with 95 % bootstrap intervals, and the headline judged on intervals
  (:mod:`~selfex_marl.experiments.common.verdict`).

Validation and test runs are ``--report-intervals`` long (Table 2's length), training runs
``--intervals``. Files under ``--out``: ``best.json`` (the pick: ``"selfex"`` is what
``--best`` and ``--selfex-config`` read), ``search.md``, ``convergence.csv`` and
``convergence.png`` (the best feasible training score against trials, and whether more
trials would help: :func:`stall`).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import optuna  # noqa: E402

from selfex_marl.agents.config import SelfExConfig  # noqa: E402
from selfex_marl.experiments.common import verdict  # noqa: E402
from selfex_marl.experiments.common.run_store import RunSpec, load_record, run_all, run_path  # noqa: E402
from selfex_marl.experiments.search.space import Runs, Settings, config_of  # noqa: E402
from selfex_marl.experiments.common.statistics import improvement_over_last_quarter, mean_interval, stalled  # noqa: E402
from selfex_marl.experiments.common.tables import run_measures  # noqa: E402
from selfex_marl.patterns import PATTERN_NAMES  # noqa: E402
from selfex_marl.runtime.executor import Executor  # noqa: E402
from selfex_marl.runtime.io import write_result, write_text, write_with_sidecar  # noqa: E402

MEASURE_TITLES = {"avg_delta_s": "avgΔS", "net_travel": "net travel", "energy": "EnC_tot"}


def _pattern_spec(runs: Runs, name: str, seed: int, intervals: int) -> RunSpec:
    return RunSpec(name, name, seed, intervals, "table", replace(runs.physics, max_intervals=intervals),
                   None, None, runs.code)


def _selfex_spec(runs: Runs, config: SelfExConfig, seed: int, intervals: int) -> RunSpec:
    return replace(runs.spec(config, seed), intervals=intervals,
                   physics=replace(runs.physics, max_intervals=intervals))


def play(specs: Sequence[RunSpec], executor: Executor, runs_dir: Path, cache_dir: Path | None, desc: str,
         progress: bool = True) -> list[dict[str, Any]]:
    """The records of ``specs``, in order: read from ``runs_dir`` when their key matches, else run.

    Raises:
        RuntimeError: a run failed (the others are kept on disk).
    """
    paths = [run_path(runs_dir, spec) for spec in specs]
    records = {path: load_record(path, spec.key) for spec, path in zip(specs, paths)}
    todo = [(spec, path) for spec, path in zip(specs, paths) if records[path] is None]
    computed, errors = run_all(todo, executor, cache_dir, len(specs) - len(todo), len(specs), desc, progress)
    if errors:
        raise RuntimeError(f"{len(errors)} {desc} run(s) failed, first: {errors[0]}")
    records.update((runs_dir / name, record) for name, record in computed.items())
    return [records[path] for path in paths]


def pattern_measures(runs: Runs, seeds: Sequence[int], intervals: int, executor: Executor, runs_dir: Path,
                     cache_dir: Path | None, progress: bool = True) -> dict[str, dict[str, list[float]]]:
    """Per pattern, per measure, one value per seed (:func:`~selfex_marl.experiments.common.tables.run_measures`)."""
    specs = [_pattern_spec(runs, name, seed, intervals) for name in PATTERN_NAMES for seed in seeds]
    records = play(specs, executor, runs_dir, cache_dir, "patterns", progress)
    edge = runs.physics.cube_edge
    return {name: run_measures(records[i * len(seeds):(i + 1) * len(seeds)], edge)
            for i, name in enumerate(PATTERN_NAMES)}


def energy_limit(patterns: dict[str, dict[str, list[float]]]) -> float:
    """The headline's budget: :data:`~selfex_marl.experiments.common.verdict.ENERGY_FACTOR` × the cheapest pattern's mean EnC_tot."""
    return verdict.ENERGY_FACTOR * min(float(np.mean(p["energy"])) for p in patterns.values())


def is_feasible(trial: optuna.trial.FrozenTrial) -> bool:
    """Whether a constrained trial met its constraints (all <= 0; one without any did not)."""
    return bool(trial.constraints) and all(c <= 0 for c in trial.constraints.values())


def rank(trial: optuna.trial.FrozenTrial, limit: float) -> tuple[bool, float, int]:
    """Sort key of trials, best first: feasible ones by score, then the others by excess energy."""
    if is_feasible(trial):
        return (False, -trial.values[0], trial.number)
    return (True, trial.user_attrs["train"]["energy_mean"] - limit, trial.number)


def distinct(trials: Sequence[optuna.trial.FrozenTrial]) -> list[optuna.trial.FrozenTrial]:
    """``trials`` without those whose training runs repeat an earlier one's, to the bit (the
    first is kept): settings that differ only where they do not act, e.g. a constant of a
    switched-off reading, play the same runs."""
    seen: set[tuple] = set()
    kept = []
    for t in trials:
        train = t.user_attrs["train"]
        runs = tuple(zip(train["energy"], train["avg_delta_s"], train["net_travel"]))
        if runs not in seen:
            seen.add(runs)
            kept.append(t)
    return kept


def convergence(trials: Sequence[optuna.trial.FrozenTrial], measure: str) -> list[dict[str, Any]]:
    """One row per completed trial, in trial order: its score, mean EnC_tot, feasibility and
    the best feasible score so far (NaN before the first feasible trial)."""
    rows, best = [], math.nan
    for t in sorted(trials, key=lambda t: t.number):
        feasible = is_feasible(t)
        if feasible and not t.values[0] <= best:  # also replaces NaN
            best = t.values[0]
        rows.append({"trial": t.number, "value": t.values[0], "energy": t.user_attrs["train"]["energy_mean"],
                     "feasible": feasible, "best_feasible": best,
                     "std": t.user_attrs["train"][f"{measure}_std"], "runs": len(t.user_attrs["train"]["seeds"])})
    return rows


def stall(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Whether more trials would help, by the searches' one stall rule
    (:func:`~selfex_marl.experiments.common.statistics.stalled`): the best feasible score's gain
    over the last quarter of trials against the noise of that best score (its standard error over
    the training runs, σ/√runs; unknown, so never stalled, with one run).
    """
    if not rows or not math.isfinite(rows[-1]["best_feasible"]):
        return {"trials": len(rows), "stalled": False, "gain_last_quarter": math.nan, "noise": math.nan}
    final = rows[-1]
    best = [r["best_feasible"] if math.isfinite(r["best_feasible"]) else -math.inf for r in rows]
    best_row = next(r for r in rows if r["feasible"] and r["value"] == final["best_feasible"])
    noise = best_row["std"] / math.sqrt(best_row["runs"]) if best_row["runs"] > 1 else math.nan
    return {"trials": len(rows), "from_trial": rows[len(rows) - math.ceil(len(rows) / 4) - 1]["trial"],
            "gain_last_quarter": improvement_over_last_quarter(best), "noise": noise,
            "stalled": bool(math.isfinite(noise) and stalled(best, noise, 1))}


def pick(candidates: Sequence[dict[str, Any]], limit: float, measure: str) -> dict[str, Any]:
    """The feasible candidate (validation mean EnC_tot <= ``limit``) with the largest mean
    ``measure``; when none is feasible, the one with the smallest mean EnC_tot."""
    feasible = [c for c in candidates if c["validation"]["energy"]["mean"] <= limit]
    if feasible:
        return max(feasible, key=lambda c: c["validation"][measure]["mean"])
    return min(candidates, key=lambda c: c["validation"]["energy"]["mean"])


def intervals_of(measures: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    """Mean and 95 % bootstrap interval of each measure."""
    return {name: mean_interval(values).as_dict() for name, values in measures.items()}


def write_report(out: Path, study: optuna.Study, runs: Runs, settings: Settings, executor: Executor,
                 runs_dir: Path, training_patterns: dict[str, dict[str, list[float]]], progress: bool = True) -> str:
    """Runs the validation and test phases (``settings``: their seeds, length and finalists), writes
    the four files; returns a short summary.

    ``training_patterns`` are :func:`pattern_measures` on the training seeds and length (the
    runs the energy limit came from), drawn beside the convergence.

    The finalists are the best feasible trials on the training seeds, then (when fewer are
    feasible) the least infeasible ones (:func:`rank`), each with training runs of its own
    (:func:`distinct`).

    Raises:
        ValueError: no trial is complete.
    """
    objective = runs.objective
    measure = objective.measure
    complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    rows = convergence(complete, measure)
    if not complete:
        raise ValueError("the study has no completed trial: nothing to report")
    ranked = sorted(complete, key=lambda t: rank(t, objective.energy_limit))
    feasible = [t for t in ranked if is_feasible(t)]
    default = SelfExConfig()
    finalists = [(t.number, config_of(t.params)) for t in distinct(ranked)[:settings.finalists]]
    if all(config != default for _, config in finalists):
        finalists.append(("default", default))
    edge = runs.physics.cube_edge
    validation_patterns = pattern_measures(runs, settings.validation_seeds, settings.report_intervals, executor,
                                           runs_dir, settings.cache_dir, progress)
    limit = energy_limit(validation_patterns)
    specs = [_selfex_spec(runs, config, seed, settings.report_intervals)
             for _, config in finalists for seed in settings.validation_seeds]
    records = play(specs, executor, runs_dir, settings.cache_dir, "validation", progress)
    n = len(settings.validation_seeds)
    by_trial = {t.number: t for t in complete}
    candidates = []
    for i, (number, config) in enumerate(finalists):
        measures = run_measures(records[i * n:(i + 1) * n], edge)
        train = by_trial[number].user_attrs["train"] if number in by_trial else None
        candidates.append({"trial": number, "selfex": asdict(config), "train": train,
                           "validation": intervals_of(measures)})
    chosen = pick(candidates, limit, measure)
    test_patterns = pattern_measures(runs, settings.test_seeds, settings.report_intervals, executor, runs_dir,
                                     settings.cache_dir, progress)
    picked = default if chosen["trial"] == "default" else config_of(by_trial[chosen["trial"]].params)
    specs = [_selfex_spec(runs, config, seed, settings.report_intervals)
             for config in (default, picked) for seed in settings.test_seeds]
    records = play(specs, executor, runs_dir, settings.cache_dir, "test", progress)
    m = len(settings.test_seeds)
    measured = {**test_patterns, "SelfEx": run_measures(records[:m], edge),
                "SelfEx-best": run_measures(records[m:], edge)}
    tested = verdict.verdict(measured, ["SelfEx", "SelfEx-best"], PATTERN_NAMES)
    summary = {
        "objective": asdict(objective), "trials": len(complete),
        "failed_trials": len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.FAIL,))),
        "feasible_trials": len(feasible), "seeds": list(runs.seeds), "intervals": runs.intervals,
        "validation_seeds": list(settings.validation_seeds), "test_seeds": list(settings.test_seeds),
        "report_intervals": settings.report_intervals, "validation_energy_limit": limit,
        "convergence": stall(rows),
    }
    best = {**chosen, "test": {"intervals": {name: intervals_of(v) for name, v in measured.items()},
                               "verdict": tested}, "finalists": candidates, "search": summary}
    stored = {**runs.stored(), "report": settings.stored_report()}
    write_result(out / "best.json", best, stored)
    write_with_sidecar(out / "convergence.csv", format_convergence(rows), stored)
    plot_convergence(out / "convergence.png", rows, objective, training_patterns, measure)
    text = format_report(best)
    write_text(out / "search.md", text)  # numbers: best.json beside it
    return text


def format_convergence(rows: Sequence[dict[str, Any]]) -> str:
    """``convergence.csv``: trial, score, EnC_tot, feasible, best feasible so far."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["trial", "value", "energy", "feasible", "best_feasible"])
    for r in rows:
        writer.writerow([r["trial"], f"{r['value']:.6g}", f"{r['energy']:.6g}", r["feasible"],
                         "" if not math.isfinite(r["best_feasible"]) else f"{r['best_feasible']:.6g}"])
    return buffer.getvalue()


def _cell(interval: dict[str, float], digits: int) -> str:
    return f"{interval['mean']:.{digits}f} [{interval['low']:.{digits}f}, {interval['high']:.{digits}f}]"


def format_report(best: dict[str, Any]) -> str:
    """``search.md``: the convergence, the finalists on validation, the pick and the default on test."""
    s = best["search"]
    measure = s["objective"]["measure"]
    c = s["convergence"]
    lines = [
        "# Constrained search: pick on validation, report on test", "",
        f"Maximise the mean {MEASURE_TITLES[measure]} subject to mean EnC_tot <= "
        f"{s['objective']['energy_limit']:.3f} (1.02 × the cheapest pattern's) over training seeds "
        f"{_seeds(s['seeds'])}, {s['intervals']} intervals per run: {s['trials']} trials completed "
        f"({s['feasible_trials']} feasible, {s['failed_trials']} failed).", "",
        f"Convergence: over the last quarter of trials (from trial {c.get('from_trial', '—')}) the best feasible "
        f"score rose by {c['gain_last_quarter']:.4f}; the noise of that score (σ/√runs) is {c['noise']:.4f}: "
        + ("stalled, more trials of this search are unlikely to help." if c["stalled"]
           else "not stalled, more trials may still help."), "",
        f"## Finalists on the validation seeds {_seeds(s['validation_seeds'])} ({s['report_intervals']} intervals; "
        f"EnC_tot limit {s['validation_energy_limit']:.3f})", "",
        "| trial | training score | EnC_tot | avgΔS | net travel |", "|---|---:|---:|---:|---:|",
    ]
    for f in best["finalists"]:
        score = "—" if f["train"] is None else f"{f['train'][f'{measure}_mean']:.3f}"
        v = f["validation"]
        lines.append(f"| {f['trial']}{' (picked)' if f['trial'] == best['trial'] else ''} | {score} | "
                     f"{_cell(v['energy'], 2)} | {_cell(v['avg_delta_s'], 3)} | {_cell(v['net_travel'], 3)} |")
    lines += ["", f"## On the test seeds {_seeds(s['test_seeds'])} ({s['report_intervals']} intervals)", "",
              "| controller | runs | EnC_tot | avgΔS | net travel |", "|---|---:|---:|---:|---:|"]
    runs = best["test"]["verdict"]["runs"]
    for name, v in best["test"]["intervals"].items():
        lines.append(f"| {name} | {runs[name]} | {_cell(v['energy'], 2)} | {_cell(v['avg_delta_s'], 3)} | "
                     f"{_cell(v['net_travel'], 3)} |")
    lines += ["", "SelfEx is the default configuration, SelfEx-best the pick. Cells: mean [95 % bootstrap "
              "interval].", "", verdict.format_verdict(best["test"]["verdict"]).replace("# ", "## ", 1)]
    return "\n".join(lines).rstrip() + "\n"


def _seeds(seeds: Sequence[int]) -> str:
    contiguous = list(seeds) == list(range(seeds[0], seeds[0] + len(seeds)))
    return f"{seeds[0]}-{seeds[-1]}" if contiguous and len(seeds) > 1 else ",".join(map(str, seeds))


def plot_convergence(path: Path, rows: Sequence[dict[str, Any]], objective: Any,
                     patterns: dict[str, dict[str, list[float]]], measure: str) -> Path:
    """Every trial's training score (feasible or not), the best feasible so far, and the patterns' means
    on the same training seeds and length."""
    fig, ax = plt.subplots(figsize=(8, 5), dpi=110)
    ok = [r for r in rows if r["feasible"]]
    over = [r for r in rows if not r["feasible"]]
    ax.scatter([r["trial"] for r in over], [r["value"] for r in over], s=5, color="tab:red", alpha=0.25,
               label=f"over the energy limit ({len(over)})")
    ax.scatter([r["trial"] for r in ok], [r["value"] for r in ok], s=5, color="0.5", alpha=0.5,
               label=f"within the limit ({len(ok)})")
    ax.step([r["trial"] for r in rows], [r["best_feasible"] for r in rows], where="post", color="tab:blue",
            label="best within the limit so far")
    for i, (name, runs) in enumerate(sorted(patterns.items(), key=lambda item: np.mean(item[1][measure]))):
        value = float(np.mean(runs[measure]))
        ax.axhline(value, color="black", lw=0.6, ls=":")
        ax.annotate(name, (0.99 - 0.07 * (i % 2), value), xycoords=("axes fraction", "data"),
                    textcoords="offset points", xytext=(0, 2), fontsize=7, ha="right")  # alternate: close lines
    values = [r["value"] for r in rows] + [float(np.mean(runs[measure])) for runs in patterns.values()]
    ax.set_ylim(min(0.0, *values), 1.08 * max(values))
    ax.set_xlabel("trial")
    ax.set_ylabel(f"mean {MEASURE_TITLES[measure]} per interval, training seeds (dotted: the patterns)")
    ax.set_title(f"Constrained search: {MEASURE_TITLES[measure]} under EnC_tot <= {objective.energy_limit:.2f}")
    ax.legend(fontsize=7, loc="lower center")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
