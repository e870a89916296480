"""What ``selfex search`` writes once its trials are done: the front on held-out seeds.

Every Pareto-optimal trial of the study and the default configuration run on the
held-out seeds; the patterns run once (deterministic). Then:

* ``pareto.csv`` - one row per front configuration: its searched fields, training and
  held-out means and σ (ddof = 1) of EnC_tot and avgΔS, whether it meets the headline;
* ``front.png`` - the EnC_tot-avgΔS plane (see :func:`plot_front`);
* ``best.json`` - ``{"selfex": {...}, "train": {...}, "holdout": {...}, "headline": {...}}``
  for the configuration that best meets the headline on the held-out seeds.

The headline (the paper's claim, as its Table 2 shows it): avgΔS above every pattern's
and EnC_tot no more than 2 % above the cheapest pattern's. A configuration that meets
it on the held-out seeds with the largest avgΔS is the best; when none does, the one
with the smallest shortfall, the sum of its relative excess energy and relative
avgΔS gap.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import optuna  # noqa: E402

from selfex_marl.agents.config import SelfExConfig  # noqa: E402
from selfex_marl.experiments.common.paper import TABLE_2  # noqa: E402
from selfex_marl.experiments.common.run_store import RunSpec, load_record, run_all, run_path  # noqa: E402
from selfex_marl.experiments.search.space import SPACE, Runs, config_of, summarise  # noqa: E402
from selfex_marl.patterns import PATTERN_NAMES  # noqa: E402
from selfex_marl.runtime.executor import Executor  # noqa: E402
from selfex_marl.runtime.io import write_result, write_with_sidecar  # noqa: E402

ENERGY_MARGIN = 0.02
"""The headline allows EnC_tot up to 2 % above the cheapest pattern's."""


def headline(patterns: dict[str, dict[str, Any]]) -> dict[str, float]:
    """The targets from the patterns' measures: the energy limit and the avgΔS to beat."""
    cheapest = min(p["energy_mean"] for p in patterns.values())
    return {"cheapest_pattern_energy": cheapest, "energy_limit": cheapest * (1 + ENERGY_MARGIN),
            "best_pattern_avg_delta_s": max(p["avg_delta_s_mean"] for p in patterns.values())}


def judge(stats: dict[str, Any], target: dict[str, float]) -> dict[str, Any]:
    """Whether ``stats`` meet the headline, and by how much they miss it (relative, >= 0)."""
    excess = max(0.0, (stats["energy_mean"] - target["energy_limit"]) / target["cheapest_pattern_energy"])
    gap = max(0.0, (target["best_pattern_avg_delta_s"] - stats["avg_delta_s_mean"]) / target["best_pattern_avg_delta_s"])
    meets = stats["energy_mean"] <= target["energy_limit"] and stats["avg_delta_s_mean"] > target["best_pattern_avg_delta_s"]
    return {"meets": meets, "energy_excess": excess, "avg_delta_s_gap": gap, "shortfall": excess + gap}


def _stats(records: list[dict[str, Any]]) -> dict[str, Any]:
    return summarise(records)


def write_report(out: Path, study: optuna.Study, runs: Runs, executor: Executor, runs_dir: Path,
                 cache_dir: Path | None, upper_bound: dict[str, Any] | None = None, progress: bool = True) -> str:
    """Runs the held-out seeds of the front, writes the three files; returns a short text summary.

    ``upper_bound`` is :func:`~selfex_marl.experiments.fixed_mix.study.read_best` of an
    ``fixed_mix.json`` (or an earlier ``upper_bound.json``): the best fixed mix found, plotted beside the front (or None).

    Raises:
        ValueError: the study has no completed trial.
    """
    front = sorted(study.best_trials, key=lambda t: (t.values[0], -t.values[1], t.number))
    if not front:
        raise ValueError("the study has no completed trial: nothing to report")
    configs = {t.number: config_of(t.params) for t in front}
    default = SelfExConfig()
    pattern_specs = {name: RunSpec(name, name, 0, runs.intervals, "table",
                                   replace(runs.physics, max_intervals=runs.intervals), None, None,
                                   runs.code) for name in PATTERN_NAMES}
    wanted: dict[Path, RunSpec] = {}
    plan: dict[Any, list[Path]] = {}
    for key, config in [*configs.items(), ("default", default)]:
        plan[key] = []
        for seed in runs.holdout_seeds:
            spec = runs.spec(config, seed)
            path = run_path(runs_dir, spec)
            wanted[path] = spec
            plan[key].append(path)
    for name, spec in pattern_specs.items():
        path = run_path(runs_dir, spec)
        wanted[path] = spec
        plan[name] = [path]
    records = {path: load_record(path, spec.key) for path, spec in wanted.items()}
    todo = [(spec, path) for path, spec in wanted.items() if records[path] is None]
    computed, errors = run_all(todo, executor, cache_dir, len(wanted) - len(todo), len(wanted), "held-out", progress)
    records.update((runs_dir / name, record) for name, record in computed.items())
    if errors:
        raise RuntimeError(f"{len(errors)} held-out run(s) failed, first: {errors[0]}")

    patterns = {name: _stats([records[p] for p in plan[name]]) for name in PATTERN_NAMES}
    target = headline(patterns)
    rows = []
    for trial in front:
        holdout = _stats([records[p] for p in plan[trial.number]])
        rows.append({"trial": trial.number, "selfex": asdict(configs[trial.number]),
                     "train": trial.user_attrs["train"], "holdout": holdout, "headline": judge(holdout, target)})
    default_holdout = _stats([records[p] for p in plan["default"]])
    default_train = next((t.user_attrs.get("train") for t in study.trials
                          if t.state == optuna.trial.TrialState.COMPLETE and config_of(t.params) == default), None)
    meeting = [r for r in rows if r["headline"]["meets"]]
    best = (max(meeting, key=lambda r: r["holdout"]["avg_delta_s_mean"]) if meeting
            else min(rows, key=lambda r: r["headline"]["shortfall"]))
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    summary = {
        "trials": len(complete), "failed_trials": sum(1 for t in study.trials if t.state == optuna.trial.TrialState.FAIL),
        "seeds": list(runs.seeds), "holdout_seeds": list(runs.holdout_seeds), "intervals": runs.intervals,
        "front_size": len(rows), "meeting_headline": len(meeting),
        "patterns": {name: {k: s[k] for k in ("energy_mean", "avg_delta_s_mean")} for name, s in patterns.items()},
        "default": {"train": default_train, "holdout": default_holdout, "headline": judge(default_holdout, target)},
        "upper_bound": upper_bound and {k: upper_bound[k] for k in ("energy", "avg_delta_s", "assignment")},
    }
    write_with_sidecar(out / "pareto.csv", format_csv(rows), runs.stored())
    write_result(out / "best.json", {**best, "target": target, "search": summary}, runs.stored())
    plot_front(out / "front.png", complete, rows, patterns, default_holdout, upper_bound, target)
    verdict = ("meets the headline on the held-out seeds" if best["headline"]["meets"] else
               f"misses the headline by {100 * best['headline']['energy_excess']:.1f} % energy and "
               f"{100 * best['headline']['avg_delta_s_gap']:.1f} % avgΔS")
    h = best["holdout"]
    return (f"{len(complete)} trials, {len(rows)} on the front, {len(meeting)} meet the headline on "
            f"{len(runs.holdout_seeds)} held-out seeds.\nbest: trial {best['trial']}, held-out EnC_tot "
            f"{h['energy_mean']:.2f} ± {h['energy_std']:.2f}, avgΔS {h['avg_delta_s_mean']:.3f} ± "
            f"{h['avg_delta_s_std']:.3f}: {verdict} (EnC_tot <= {target['energy_limit']:.2f}, avgΔS > "
            f"{target['best_pattern_avg_delta_s']:.3f}).\nwrote {out}/pareto.csv, front.png, best.json")


CSV_STATS = ("energy_mean", "energy_std", "avg_delta_s_mean", "avg_delta_s_std")


def format_csv(rows: list[dict[str, Any]]) -> str:
    """``pareto.csv``: one line per front configuration."""
    names = [p.name for p in SPACE] + ["k_ext"]  # what the search varies
    header = ["trial", *names, *(f"train_{s}" for s in CSV_STATS), *(f"holdout_{s}" for s in CSV_STATS),
              "meets_headline", "shortfall"]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for r in rows:
        writer.writerow([r["trial"], *(r["selfex"][n] for n in names),
                         *(_cell(r["train"][s]) for s in CSV_STATS), *(_cell(r["holdout"][s]) for s in CSV_STATS),
                         r["headline"]["meets"], _cell(r["headline"]["shortfall"])])
    return buffer.getvalue()


def _cell(value: float) -> str:
    return "" if not math.isfinite(value) else f"{value:.6g}"


def plot_front(path: Path, trials: list, rows: list[dict[str, Any]], patterns: dict[str, dict[str, Any]],
               default: dict[str, Any], bound: dict[str, Any] | None, target: dict[str, float]) -> Path:
    """The EnC_tot-avgΔS plane: every trial, the training front, its held-out points, the
    patterns, the paper's SelfEx, the default configuration, the best fixed mix found, the headline region."""
    fig, ax = plt.subplots(figsize=(8, 6), dpi=110)
    ax.scatter([t.values[0] for t in trials], [t.values[1] for t in trials], s=8, color="0.8",
               label=f"trials, training seeds ({len(trials)})")
    ordered = sorted(rows, key=lambda r: r["train"]["energy_mean"])
    ax.plot([r["train"]["energy_mean"] for r in ordered], [r["train"]["avg_delta_s_mean"] for r in ordered],
            "o-", color="tab:blue", ms=4, label="Pareto front, training seeds")
    ax.errorbar([r["holdout"]["energy_mean"] for r in ordered], [r["holdout"]["avg_delta_s_mean"] for r in ordered],
                xerr=[_finite(r["holdout"]["energy_std"]) for r in ordered],
                yerr=[_finite(r["holdout"]["avg_delta_s_std"]) for r in ordered],
                fmt="s", color="tab:orange", ms=4, elinewidth=0.6, label="front, held-out seeds (± σ)")
    for i, (name, s) in enumerate(patterns.items()):
        ax.scatter(s["energy_mean"], s["avg_delta_s_mean"], marker="^", color="black", zorder=3)
        ax.annotate(name, (s["energy_mean"], s["avg_delta_s_mean"]), textcoords="offset points",
                    xytext=(4, 4 if i % 2 == 0 else -10), fontsize=8)  # alternate: Type1 and Type4 sit close
    paper = TABLE_2["SelfEx"]
    ax.scatter(paper["energy"], paper["avg_delta_s"], marker="*", s=160, color="tab:red", zorder=4,
               label=f"paper's SelfEx ({paper['energy']} / {paper['avg_delta_s']})")
    ax.errorbar(default["energy_mean"], default["avg_delta_s_mean"], xerr=_finite(default["energy_std"]),
                yerr=_finite(default["avg_delta_s_std"]), fmt="D", color="tab:green", ms=6, zorder=4,
                label="default config, held-out seeds")
    if bound is not None:
        ax.scatter(bound["energy"], bound["avg_delta_s"], marker="P", s=120, color="tab:purple", zorder=4,
                   label="best fixed mix found (offline search)")
    low, _ = ax.get_xlim()
    _, high = ax.get_ylim()
    ax.fill_between([min(low, target["energy_limit"] - 1), target["energy_limit"]],
                    target["best_pattern_avg_delta_s"], max(high, paper["avg_delta_s"] + 0.05),
                    color="tab:green", alpha=0.08, label="headline: avgΔS > every pattern, EnC_tot ≤ cheapest + 2 %")
    ax.set_xlabel("EnC_tot per interval")
    ax.set_ylabel("avgΔS per interval (cube edges)")
    ax.set_title("SelfEx search: energy against distance")
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _finite(value: float) -> float:
    return value if math.isfinite(value) else 0.0
