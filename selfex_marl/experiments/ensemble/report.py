"""The ensemble's table: per physics, the patterns' ranking and τ against Table 2, and SelfEx
against each pattern; and whether the verdict depends on the physics.

Pure functions of ``member.json`` contents (:func:`~selfex_marl.experiments.ensemble.study.summarise`).
A SelfEx row *beats* a pattern when the 95 % interval of their difference of avgΔS lies above 0
(↑), *loses* when it lies below (↓), and *ties* otherwise (=), as
:func:`~selfex_marl.experiments.common.verdict.judge` judges it.
"""

from __future__ import annotations

from collections import Counter
from typing import Any, Mapping, Sequence

import numpy as np

from selfex_marl.experiments.common import statistics
from selfex_marl.experiments.common.paper import TABLE_2
from selfex_marl.experiments.common.statistics import Interval, kendall_tau
from selfex_marl.experiments.common.verdict import ENERGY_FACTOR, FAILS, HOLDS, UNDECIDED, judge
from selfex_marl.patterns import PATTERN_NAMES

MARKS = {HOLDS: "↑", FAILS: "↓", UNDECIDED: "="}
SELFEX_ROWS = ("SelfEx", "SelfEx-best")
PART_NAMES = {"headline": "the headline", "avg_delta_s_above_every_pattern": "avgΔS above every pattern",
              "energy_within_limit": f"EnC_tot ≤ {ENERGY_FACTOR} × the cheapest pattern's"}


def taus(means: np.ndarray, target: Sequence[float]) -> np.ndarray:
    """Kendall's τ-b of each row of ``means`` (resamples × patterns) against ``target``, as
    :func:`~selfex_marl.experiments.common.statistics.kendall_tau` counts ties; NaN where a row is all ties."""
    i, j = np.triu_indices(len(target), 1)
    target = np.asarray(target, dtype=float)
    a, b = np.sign(means[:, i] - means[:, j]), np.sign(target[i] - target[j])
    concordant, discordant = ((a * b) > 0).sum(axis=1), ((a * b) < 0).sum(axis=1)
    ties_a, ties_b = ((a == 0) & (b != 0)).sum(axis=1), ((a != 0) & (b == 0)).sum(axis=1)
    denominator = np.sqrt((concordant + discordant + ties_a) * (concordant + discordant + ties_b))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denominator > 0, (concordant - discordant) / denominator, np.nan)


def ranking(avg_delta_s: Mapping[str, Sequence[float]], seed: int = 0,
            resamples: int = statistics.RESAMPLES) -> dict[str, Any]:
    """The patterns by mean avgΔS (largest first), and Kendall's τ of their means against Table 2's
    with a 95 % percentile-bootstrap interval (each pattern's runs resampled on their own).

    Args:
        avg_delta_s: per pattern, one value per run.

    Returns:
        ``{"ranking": [names], "kendall_tau": {"mean", "low", "high"} or None}``: None with fewer
        than two patterns, or when every pattern's mean is the same.
    """
    names = [name for name in PATTERN_NAMES if avg_delta_s.get(name)]
    means = {name: float(np.mean(avg_delta_s[name])) for name in names}
    order = sorted(names, key=lambda name: -means[name])
    target = [TABLE_2[name]["avg_delta_s"] for name in names]
    try:
        tau = kendall_tau([means[name] for name in names], target)
    except ValueError:  # fewer than two patterns, or all tied
        return {"ranking": order, "kendall_tau": None}
    rng = np.random.default_rng(seed)
    resampled = np.column_stack([
        np.asarray(avg_delta_s[name], dtype=float)[rng.integers(0, len(avg_delta_s[name]),
                                                                 (resamples, len(avg_delta_s[name])))].mean(axis=1)
        for name in names])
    tail = 100 * (1 - statistics.LEVEL) / 2
    low, high = np.nanpercentile(taus(resampled, target), [tail, 100 - tail])
    return {"ranking": order, "kendall_tau": Interval(tau, float(low), float(high)).as_dict()}


def beats(entry: Mapping[str, Any], row: str) -> dict[str, str]:
    """Per pattern, whether ``row`` beats it on avgΔS (holds), loses (fails) or neither (undecided)."""
    return {c["pattern"]: judge([Interval(**c["avg_delta_s"]["difference"])])
            for c in entry["verdict"]["comparisons"] if c["selfex"] == row}


def answers(entries: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The headline per physics: for each member and SelfEx row, each part's answer and, per
    pattern, whether the row beats it on avgΔS."""
    result = []
    for entry in entries:
        answer: dict[str, Any] = {"physics": entry["key"], "name": entry["name"], "mujoco": entry["mujoco"],
                                  "farthest_pattern": entry["ranking"][0] if entry["ranking"] else None}
        for row, h in entry["verdict"]["headline"].items():
            answer[row] = {**{part: h[part] for part in (*PART_NAMES, "net_travel_above_every_pattern")},
                           "beats_on_avg_delta_s": beats(entry, row)}
        result.append(answer)
    return result


def conclusions(entries: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Counts over the physics: per SelfEx row, each headline part's answers and each pattern's
    beats; the farthest pattern; τ's range. ``depends_on_physics``: per row, whether the
    headline's answer differs between two physics, and the patterns whose beats do."""
    found: dict[str, Any] = {"physics": len(entries),
                             "farthest_pattern": dict(Counter(e["ranking"][0] for e in entries if e["ranking"]))}
    tau = [e["kendall_tau"]["mean"] for e in entries if e["kendall_tau"]]
    found["kendall_tau"] = {"min": min(tau), "max": max(tau)} if tau else None
    found["rows"], found["depends_on_physics"] = {}, {}
    for row in SELFEX_ROWS:
        judged = [e for e in entries if row in e["verdict"]["headline"]]
        if not judged:
            continue
        counts = {part: dict(Counter(e["verdict"]["headline"][row][part] for e in judged)) for part in PART_NAMES}
        counts["beats_on_avg_delta_s"] = {name: dict(Counter(beats(e, row).get(name, UNDECIDED) for e in judged))
                                          for name in PATTERN_NAMES}
        found["rows"][row] = {"physics": len(judged), **counts}
        found["depends_on_physics"][row] = {
            "headline": len(counts["headline"]) > 1,
            "beats_on_avg_delta_s": [name for name, c in counts["beats_on_avg_delta_s"].items() if len(c) > 1]}
    return found


def _interval(d: Mapping[str, float], digits: int, signed: bool = True) -> str:
    sign = "+" if signed else ""
    return f"{d['mean']:{sign}.{digits}f} [{d['low']:{sign}.{digits}f}, {d['high']:{sign}.{digits}f}]"


def _ranks(names: Sequence[str], values: Mapping[str, float]) -> str:
    """``4 > 1 > 5 > 2 = 3``: the patterns' numbers, largest value first, ``=`` between equal values."""
    cell = names[0].removeprefix("Type")
    for before, name in zip(names, names[1:]):
        cell += (" = " if values[before] == values[name] else " > ") + name.removeprefix("Type")
    return cell


def _counts(counts: Mapping[str, int]) -> str:
    return ", ".join(f"{word} on {counts[key]}" for key, word in ((FAILS, "fails"), (UNDECIDED, "undecided"),
                                                                 (HOLDS, "holds")) if counts.get(key))


def summary_lines(found: Mapping[str, Any]) -> list[str]:
    """The conclusions in words, one Markdown bullet each."""
    lines = []
    for row, counts in found["rows"].items():
        depends = found["depends_on_physics"][row]
        parts = "; ".join(f"{PART_NAMES[p]} {_counts(counts[p])}" for p in PART_NAMES)
        beaten = ", ".join(f"{name} {c.get(HOLDS, 0)}/{c.get(UNDECIDED, 0)}/{c.get(FAILS, 0)}"
                           for name, c in counts["beats_on_avg_delta_s"].items())
        changing = depends["beats_on_avg_delta_s"]
        lines.append(
            f"- **{row}**, over {counts['physics']} physics: {parts}. The headline's answer "
            + ("**differs between physics**" if depends["headline"] else "**is the same on every physics**")
            + f". Against each pattern on avgΔS (beats / neither / loses, physics counted): {beaten}; "
            + (f"which of these holds depends on the physics for {', '.join(changing)}." if changing
               else "each is the same on every physics."))
    farthest = ", ".join(f"{name} on {count}" for name, count in sorted(found["farthest_pattern"].items()))
    lines.append(f"- The farthest pattern over {found['physics']} physics: {farthest}.")
    if found["kendall_tau"]:
        lines.append(f"- τ against Table 2's ranking: {found['kendall_tau']['min']:+.2f} to "
                     f"{found['kendall_tau']['max']:+.2f}.")
    return lines


def engine_column(entries: Sequence[Mapping[str, Any]]) -> str:
    """The table's version column: "MuJoCo" when every member ran on MuJoCo (its versions), else "engine"
    (each cell then names its package, e.g. ``pybullet 3.2.7``)."""
    return "MuJoCo" if all(" " not in str(e["mujoco"]) for e in entries) else "engine"


def format_table(result: Mapping[str, Any]) -> str:
    """``ensemble.md``: the settings, one table (a line per physics and SelfEx row), the
    conclusions, the physics not run yet and the files left out."""
    settings = result["settings"]
    paper = {name: TABLE_2[name]["avg_delta_s"] for name in PATTERN_NAMES}
    lines = [
        "# Table 2 and the headline across physics", "",
        "Per physics, the patterns ranked by mean avgΔS (TypeN written N, largest first; Table 2: "
        f"{_ranks(sorted(PATTERN_NAMES, key=lambda n: -paper[n]), paper)}), Kendall's τ-b of their means "
        "against Table 2's with its 95 % bootstrap interval, and each SelfEx row's avgΔS minus each "
        "pattern's (difference of means, 95 % bootstrap interval; ↑ beats, ↓ loses, = neither), its energy "
        f"margin ({ENERGY_FACTOR} × the cheapest pattern's EnC_tot − its own) and the headline (avgΔS above "
        "every pattern and a margin above 0), judged on the intervals.", "",
        f"- runs: {settings['runs']} starts × seeds (0..{settings['runs'] - 1}) per row, jittered starts "
        f"(noise scale {settings['start_noise']:g}), {settings['intervals']} intervals each",
        f"- SelfEx-best: {'the constants of --best' if settings['best'] else 'not run (no --best)'}",
        f"- compute: {result['compute_seconds']:.0f} s summed over runs; this command: {result['wall_seconds']:.0f} s "
        f"on {settings['executor']}", "",
        f"| physics | {engine_column(result['members'])} | patterns by avgΔS | τ vs Table 2 | SelfEx | avgΔS | "
        + " | ".join(f"− {name}" for name in PATTERN_NAMES) + " | energy margin | headline |",
        "|---|---|---|---|---|---:|" + "---:|" * len(PATTERN_NAMES) + "---:|---|",
    ]
    for entry in result["members"]:
        means = {name: entry["rows"][name]["avg_delta_s_mean"] for name in entry["ranking"]}
        tau = "—" if entry["kendall_tau"] is None else _interval(entry["kendall_tau"], 2)
        first = [entry["name"], entry["mujoco"], _ranks(entry["ranking"], means) if means else "—", tau]
        for row, h in entry["verdict"]["headline"].items():
            stats, judged = entry["rows"][row], beats(entry, row)
            diffs = {c["pattern"]: c["avg_delta_s"]["difference"] for c in entry["verdict"]["comparisons"]
                     if c["selfex"] == row}
            cells = [*first, row, _interval({p: stats[f"avg_delta_s_{p}"] for p in ("mean", "low", "high")}, 3, False),
                     *(f"{_interval(diffs[n], 3)} {MARKS[judged[n]]}" if n in diffs else "—" for n in PATTERN_NAMES),
                     _interval(h["energy_margin"], 2), h["headline"]]
            lines.append("| " + " | ".join(cells) + " |")
            first = ["", "", "", ""]
    lines += ["", "## Does the verdict depend on the physics?", "", *summary_lines(result["conclusions"])]
    if result["not_run"]:
        lines += ["", "Not run yet under this MuJoCo (the same command computes them, keeping every run "
                  "made so far): " + ", ".join(result["not_run"]) + "."]
    if result["left_out"]:
        lines += ["", "Left out:", "", *(f"- {line}" for line in result["left_out"])]
    return "\n".join(lines) + "\n"

