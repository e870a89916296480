"""The paper's headline as a test: SelfEx against each pattern, on intervals rather than means.

The headline (Table 2): SelfEx's avgΔS is above every pattern's while its EnC_tot is at
most :data:`ENERGY_FACTOR` times the cheapest pattern's. For each SelfEx row (the default
constants, the best searched ones) and each pattern, on avgΔS, net travel and EnC_tot:
the difference of means (SelfEx − pattern), its 95 % bootstrap interval and a one-sided
permutation p (:mod:`~selfex_marl.experiments.common.statistics`; avgΔS and net travel: "SelfEx
is larger", EnC_tot: "SelfEx is smaller").

Each part of the headline is judged on the intervals: it **holds** when every interval
lies on its side of zero, **fails** when one lies wholly on the other side, and is
**undecided** otherwise. "Above every pattern" holds only if it holds against each one (an
intersection-union test: no correction for the five comparisons is needed to keep its
error at 5 %).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from selfex_marl.experiments.common import statistics
from selfex_marl.experiments.common.statistics import difference_interval, permutation_p

ENERGY_FACTOR = 1.02
"""SelfEx may spend this much more than the cheapest pattern and still meet the headline."""
HOLDS, FAILS, UNDECIDED = "holds", "fails", "undecided"
LARGER_IS_BETTER = {"avg_delta_s": True, "net_travel": True, "energy": False}


def judge(intervals: Sequence[statistics.Interval]) -> str:
    """``holds`` if every difference is surely > 0, ``fails`` if one is surely < 0 (bounds included)."""
    if all(i.low > 0 for i in intervals):
        return HOLDS
    if any(i.high < 0 for i in intervals):
        return FAILS
    return UNDECIDED


def compare(selfex: Sequence[float], pattern: Sequence[float], measure: str, seed: int = 0) -> dict[str, Any]:
    """The difference of means (SelfEx − pattern) on ``measure``, its interval and a one-sided p."""
    difference = difference_interval(selfex, pattern, seed=seed)
    better = LARGER_IS_BETTER[measure]
    p = permutation_p(selfex, pattern, seed=seed) if better else permutation_p(pattern, selfex, seed=seed)
    return {"difference": difference.as_dict(), "p": p,
            "alternative": "SelfEx larger" if better else "SelfEx smaller"}


def _combine(parts: Sequence[str]) -> str:
    if FAILS in parts:
        return FAILS
    return HOLDS if all(part == HOLDS for part in parts) else UNDECIDED


def headline(selfex: Mapping[str, Sequence[float]], patterns: Mapping[str, Mapping[str, Sequence[float]]],
             seed: int = 0) -> dict[str, Any]:
    """The headline for one SelfEx row, judged on intervals.

    Args:
        selfex: per measure (``avg_delta_s``, ``net_travel``, ``energy``), one value per run.
        patterns: per pattern, the same.
    """
    above = {name: difference_interval(selfex["avg_delta_s"], runs["avg_delta_s"], seed=seed)
             for name, runs in patterns.items()}
    travel = {name: difference_interval(selfex["net_travel"], runs["net_travel"], seed=seed)
              for name, runs in patterns.items()}
    cheapest = min(patterns, key=lambda name: float(np.mean(patterns[name]["energy"])))
    limit = [ENERGY_FACTOR * e for e in patterns[cheapest]["energy"]]
    # within the limit: the limit minus SelfEx's energy is surely > 0
    margin = difference_interval(limit, selfex["energy"], seed=seed)
    best = max(patterns, key=lambda name: float(np.mean(patterns[name]["avg_delta_s"])))
    avg_delta_s, energy = judge(list(above.values())), judge([margin])
    return {
        "avg_delta_s_above_every_pattern": avg_delta_s,
        "energy_within_limit": energy,
        "headline": _combine([avg_delta_s, energy]),
        "net_travel_above_every_pattern": judge(list(travel.values())),
        "cheapest_pattern": cheapest,
        "energy_limit": float(np.mean(limit)),
        "energy_margin": margin.as_dict(),
        "best_pattern": best,
        "avg_delta_s_lead_over_best_pattern": above[best].as_dict(),
    }


def verdict(runs: Mapping[str, Mapping[str, Sequence[float]]], selfex_rows: Sequence[str],
            pattern_rows: Sequence[str], seed: int = 0) -> dict[str, Any]:
    """Every comparison and the headline of each SelfEx row (rows without runs are left out).

    Args:
        runs: per row label, per measure, one value per run (``tables.run_measures``).
    """
    patterns = {name: runs[name] for name in pattern_rows if runs.get(name, {}).get("energy")}
    result: dict[str, Any] = {
        "method": {
            "interval": f"{statistics.LEVEL:.0%} percentile bootstrap of the difference of means, "
                        "each group resampled on its own (unpaired)",
            "p": "one-sided permutation test of the difference of means, p = (count + 1) / (shuffles + 1)",
            "resamples": statistics.RESAMPLES, "seed": seed, "energy_factor": ENERGY_FACTOR,
            "judged": "holds: every interval on its side of 0; fails: one wholly on the other side; "
                      "otherwise undecided",
        },
        "runs": {name: len(runs[name]["energy"]) for name in [*pattern_rows, *selfex_rows] if name in runs},
        "comparisons": [],
        "headline": {},
    }
    for row in selfex_rows:
        if not runs.get(row, {}).get("energy") or not patterns:
            continue
        for name, pattern in patterns.items():
            result["comparisons"].append({
                "selfex": row, "pattern": name,
                **{measure: compare(runs[row][measure], pattern[measure], measure, seed) for measure in LARGER_IS_BETTER},
            })
        result["headline"][row] = headline(runs[row], patterns, seed)
    return result


def format_verdict(result: Mapping[str, Any]) -> str:
    """The comparisons and the headline as Markdown."""
    method = result["method"]
    lines = ["# The headline, with intervals", "",
             f"SelfEx − pattern, difference of means [{method['interval']}], and (p) the {method['p']} "
             f"({method['resamples']} shuffles); avgΔS and net travel: p of SelfEx larger, EnC_tot: of "
             "SelfEx smaller.", "",
             "| SelfEx | pattern | avgΔS | net travel | EnC_tot |",
             "|---|---|---:|---:|---:|"]
    for c in result["comparisons"]:
        cells = []
        for measure, digits in (("avg_delta_s", 3), ("net_travel", 3), ("energy", 2)):
            d = c[measure]["difference"]
            cells.append(f"{d['mean']:+.{digits}f} [{d['low']:+.{digits}f}, {d['high']:+.{digits}f}] "
                         f"(p {c[measure]['p']:.3g})")
        lines.append(f"| {c['selfex']} | {c['pattern']} | " + " | ".join(cells) + " |")
    lines += ["", f"| SelfEx | avgΔS above every pattern | EnC_tot ≤ {method['energy_factor']} × cheapest "
              "| headline | net travel above every pattern |",
              "|---|---|---|---|---|"]
    for row, h in result["headline"].items():
        lines.append(f"| {row} | {h['avg_delta_s_above_every_pattern']} | {h['energy_within_limit']} "
                     f"| {h['headline']} | {h['net_travel_above_every_pattern']} |")
    return "\n".join(lines) + "\n"
