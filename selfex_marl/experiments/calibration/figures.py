"""The physics family's figures, as PNG: the knob map and the family search.

matplotlib for the reasons of ``common/figures.py`` (static, headless, the same pixels from the
committed JSON on any machine).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from selfex_marl.experiments.calibration.constants import PAPER_TARGETS  # noqa: E402
from selfex_marl.experiments.common.figures import save_figure  # noqa: E402
from selfex_marl.experiments.calibration.family import GOAL_RELATIVE_ERROR, GOAL_TAU, JOINT_MODELS, TAU_WEIGHT  # noqa: E402
from selfex_marl.patterns import PATTERN_NAMES  # noqa: E402

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red")
"""One per joint model, in :data:`JOINT_MODELS`' order."""


def plot_knob_map(path: Path, result: Mapping[str, Any]) -> Path:
    """A heat map of :func:`~selfex_marl.experiments.calibration.knob_map.knob_map`: one row per
    variant, one column per pattern, the colour its shift ``ln(mean / the physics' own)``,
    the cell its change in percent; a row that blew up or is invalid is grey."""
    rows = result["rows"]
    shift = np.array([[row["shift"][n] if "shift" in row else np.nan for n in PATTERN_NAMES] for row in rows])
    # a factor e saturates the colour, so that small shifts stay visible beside the force and viscosity
    limit = min(max(float(np.nanmax(np.abs(shift))) if np.isfinite(shift).any() else 1.0, 0.1), 1.0)
    fig, ax = plt.subplots(figsize=(8.5, 0.32 * len(rows) + 1.6))
    cmap = plt.get_cmap("RdBu_r").with_extremes(bad="0.85")
    image = ax.imshow(np.ma.masked_invalid(shift), cmap=cmap, vmin=-limit, vmax=limit, aspect="auto")
    for i, row in enumerate(rows):
        for j, name in enumerate(PATTERN_NAMES):
            text = f"{math.expm1(row['shift'][name]):+.0%}" if "shift" in row else (
                "invalid" if "invalid" in row else "blew up")
            ax.text(j, i, text, ha="center", va="center", fontsize=7,
                    color="white" if "shift" in row and abs(row["shift"][name]) > 0.6 * limit else "black")
    labels = [f"{row['knob']}: {row['value']}" + ("" if row.get("measurable", True) else " (no effect)")
              for row in rows]
    ax.set_yticks(range(len(rows)), labels, fontsize=8)
    ax.set_xticks(range(len(PATTERN_NAMES)), PATTERN_NAMES)
    ax.xaxis.tick_top()
    bar = fig.colorbar(image, ax=ax, fraction=0.04, pad=0.02)
    bar.set_label("ln(avgΔS / the physics' own)")
    settings = result["settings"]
    means = ", ".join(f"{n} {result['base']['patterns'][n]['mean']:.2f}" for n in PATTERN_NAMES)
    paper = ", ".join(f"{PAPER_TARGETS[n]:.2f}" for n in PATTERN_NAMES)
    ax.set_title(f"one knob at a time from: {means}\n({settings['conditions']} starts x {settings['intervals']} "
                 f"intervals; Table 2: {paper})", fontsize=9)
    return save_figure(fig, path)


def goal_score() -> float:
    """The largest family score of a candidate at the goal's edge: every pattern 20 % low, τ = 0.6."""
    return abs(math.log(1 - GOAL_RELATIVE_ERROR)) + TAU_WEIGHT * (1 - GOAL_TAU)


def _convergence(ax: plt.Axes, report: Mapping[str, Any]) -> None:
    """Each scored trial's family score by joint model, the best so far, and the goal's edge."""
    scored = report.get("scored", [])
    for model, colour in zip(JOINT_MODELS, COLOURS):
        points = [(trial, score) for trial, of_model, score, *_ in scored if of_model == model]
        if points:
            x, y = zip(*points)
            ax.scatter(x, y, s=9, color=colour, alpha=0.7, label=f"{model} (last rung)")
    if report["convergence"]:
        x, y = zip(*report["convergence"])
        ax.step(x, y, where="post", color="black", label="best so far")
    ax.axhline(goal_score(), color="tab:purple", linestyle="--", label="goal's edge (±20 %, τ 0.6)")
    ax.set_yscale("log")
    ax.set_xlabel(f"trial ({report['trials']}: {report['complete']} scored on the last rung, "
                  f"{report['pruned']} pruned, {report['physics_errors']} blew up)")
    ax.set_ylabel("family score (lower is better)")
    ax.set_title(f"the search: {report['seconds'] / 3600:.1f} h of trial time, "
                 f"rungs {', '.join(report['settings'].get('rungs', []))}", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")


def _tradeoff(ax: plt.Axes, report: Mapping[str, Any]) -> None:
    """Every candidate scored on the last rung as its largest relative error (log scale)
    against its Kendall τ, by joint model, and the goal's box (±20 %, τ ≥ 0.6)."""
    scored = [row for row in report.get("scored", []) if row[4] is not None]
    jitter = np.random.default_rng(0)
    for model, colour in zip(JOINT_MODELS, COLOURS):
        points = [(tau, error) for _, of_model, _, error, tau in scored if of_model == model]
        if points:
            x, y = zip(*points)
            ax.scatter(np.array(x) + jitter.uniform(-0.03, 0.03, len(x)), y, s=10, color=colour, alpha=0.6,
                       label=model)
    ax.add_patch(Rectangle((GOAL_TAU, 1e-3), 1.05 - GOAL_TAU, GOAL_RELATIVE_ERROR - 1e-3, color="tab:purple",
                           alpha=0.2, label="the goal"))
    ax.set_yscale("log")
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(0.05, max([row[3] for row in scored] + [1.0]) * 1.2)
    ax.set_xlabel("Kendall τ-b against Table 2 (jittered ±0.03 to show ties)")
    ax.set_ylabel("largest relative error of a pattern's mean")
    ax.set_title(f"fit against order: {len(scored)} candidates on the last rung", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")


def plot_family_search(path: Path, report: Mapping[str, Any]) -> Path:
    """The family search (:func:`~selfex_marl.experiments.calibration.family.family_report`):
    its convergence beside every scored candidate's fit against its order."""
    fig, (left, right) = plt.subplots(1, 2, figsize=(14, 4.5))
    _convergence(left, report)
    _tradeoff(right, report)
    return save_figure(fig, path)
