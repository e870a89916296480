"""Figures 5-7 of the paper, redrawn from ``selfex reproduce``'s run records, as PNG.

Why matplotlib: the figures are static pictures that go into ``docs/`` and must be
redrawn the same way from saved runs on any machine, headless; matplotlib is already a
dependency, its Agg backend needs no display, and its 3D axes draw Figure 5 the way the
paper does. (rerun, the project's telemetry viewer, is for watching a run live, not for
figures in a document.)

Figure 5 choice: the paper plots the XZ ground plane against time with time as the
vertical axis, so we draw a 3D plot, X and Z on the floor, time (intervals) going up.
Each trajectory is the creature's centre (the mean of its cubes' centres).

Also the convergence of ``selfex fixed-mix`` (:func:`plot_convergence`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")  # headless: no display needed, same pixels everywhere

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from selfex_marl.experiments.common.statistics import mean_interval  # noqa: E402
from selfex_marl.experiments.common.tables import centroid_xz  # noqa: E402

SELFEX_COLOUR = "tab:blue"
WALL_COLOUR = "tab:red"


def _times(xz: np.ndarray) -> np.ndarray:
    """Time of each recorded position, in intervals (two steps per interval)."""
    return np.arange(len(xz)) / 2.0


def save_figure(fig: plt.Figure, path: Path) -> Path:
    """Writes ``fig`` as a PNG at ``path`` (its folder made if missing) and closes it."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def figure5(path: Path, patterns: dict[str, dict[str, Any]], selfex: dict[str, Any], edge: float) -> Path:
    """Trajectories of the five patterns (black) and of one SelfEx run (blue) from one start: XZ
    against time. An illustration: one seed of each, not the distribution Table 2 reports."""
    fig = plt.figure(figsize=(7.5, 7.5))
    ax = fig.add_subplot(projection="3d")
    for name, record in patterns.items():
        xz = centroid_xz(record) / edge
        t = _times(xz)
        ax.plot(xz[:, 0], xz[:, 1], t, color="black", linewidth=1.2)
        ax.text(xz[-1, 0], xz[-1, 1], t[-1], f" {name}", color="black", fontsize=8)
    xz = centroid_xz(selfex) / edge
    t = _times(xz)
    ax.plot(xz[:, 0], xz[:, 1], t, color=SELFEX_COLOUR, linewidth=2.0, label=f"SelfEx (seed {selfex['spec']['seed']})")
    ax.text(xz[-1, 0], xz[-1, 1], t[-1], " SelfEx", color=SELFEX_COLOUR, fontsize=9)
    ax.plot([], [], color="black", label="pre-coded patterns")
    ax.set_xlabel("X (cube edges)")
    ax.set_ylabel("Z (cube edges)")
    ax.set_zlabel("time (intervals)")
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(6))
    ax.view_init(elev=18, azim=-60)
    ax.legend(loc="upper left")
    ax.set_title(f"Figure 5: {int(t[-1])}-interval trajectories of the creature's centre\n"
                 f"(an illustration: one start, seed {selfex['spec']['seed']})")
    return save_figure(fig, path)


def _draw_arena(ax: plt.Axes, arena_size: float, edge: float) -> None:
    half = arena_size / 2 / edge
    ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, edgecolor=WALL_COLOUR, linewidth=3))
    ax.set_xlim(-half - 1, half + 1)
    ax.set_ylim(-half - 1, half + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("X (cube edges)")
    ax.set_ylabel("Z (cube edges)")


def _draw_run(ax: plt.Axes, record: dict[str, Any], edge: float, snapshots: int, colourbar: bool) -> None:
    units = np.asarray(record["unit_xz"], dtype=float) / edge
    xz = units.mean(axis=1)
    t = _times(xz)
    segments = np.stack([xz[:-1], xz[1:]], axis=1)
    line = LineCollection(segments, cmap="viridis", linewidth=1.8, zorder=2)
    line.set_array(t[1:])
    ax.add_collection(line)
    for step in np.linspace(0, len(units) - 1, snapshots).astype(int):
        ax.plot(units[step, :, 0], units[step, :, 1], "-o", color="0.5", markersize=2, linewidth=0.8, alpha=0.7)
    contact = np.flatnonzero(record["walls"]["contact"]) + 1  # contact[i] is read after step i
    if len(contact):
        ax.plot(xz[contact, 0], xz[contact, 1], "x", color=WALL_COLOUR, markersize=4, alpha=0.5, zorder=1,
                label="unit touches a wall (centre shown)")
        ax.legend(loc="lower right", fontsize=7)
    ax.plot(*xz[0], "o", color="black", markersize=4)
    low, high = units.reshape(-1, 2).min(axis=0) - 1, units.reshape(-1, 2).max(axis=0) + 1
    (x0, x1), (z0, z1) = ax.get_xlim(), ax.get_ylim()
    ax.set_xlim(min(x0, low[0]), max(x1, high[0]))  # a run that left the arena stays in view
    ax.set_ylim(min(z0, low[1]), max(z1, high[1]))
    if colourbar:
        plt.colorbar(line, ax=ax, label="time (intervals)", shrink=0.8)


def figure6(path: Path, record: dict[str, Any], arena_size: float, edge: float) -> Path:
    """The long SelfEx run in the XZ plane, walls in red; grey: the chain at a few instants."""
    fig, ax = plt.subplots(figsize=(7.5, 7))
    _draw_arena(ax, arena_size, edge)
    _draw_run(ax, record, edge, snapshots=8, colourbar=True)
    ax.set_title(f"Figure 6: SelfEx over {record['result']['intervals']} intervals (walls in red)\n"
                 f"(an illustration: one start, seed {record['spec']['seed']})")
    return save_figure(fig, path)


def figure6_all(path: Path, records: Sequence[dict[str, Any]], arena_size: float, edge: float) -> Path:
    """Every long run (SelfEx and the patterns) side by side, for the obstacle comparison."""
    columns = 3
    rows = -(-len(records) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5 * columns, 5 * rows), squeeze=False)
    for ax, record in zip(axes.flat, records):
        _draw_arena(ax, arena_size, edge)
        _draw_run(ax, record, edge, snapshots=5, colourbar=False)
        ax.set_title(f"{record['spec']['label']}, {record['result']['intervals']} intervals")
    for ax in list(axes.flat)[len(records):]:
        ax.set_visible(False)
    seeds = sorted({record["spec"]["seed"] for record in records})
    fig.suptitle(f"Long runs in the arena, one start each (seed {', '.join(map(str, seeds))}): an illustration "
                 "(colour: time, red x: a unit touches a wall)")
    return save_figure(fig, path)


PATTERN_STYLES = {  # Figure 7's patterns: the cheapest, then the costliest two
    "Type3": {"color": "tab:green", "linestyle": "-", "marker": "s"},
    "Type2": {"color": "tab:red", "linestyle": "--", "marker": "^"},
    "Type5": {"color": "tab:orange", "linestyle": ":", "marker": "o"},
}


def selfex_label(runs: int) -> str:
    """Legend label of SelfEx's thick line: the run itself, or the mean of several."""
    return "SelfEx, one run" if runs == 1 else f"SelfEx, mean of {runs} runs"


def figure7(path: Path, selfex: Sequence[dict[str, Any]], patterns: dict[str, dict[str, Any]]) -> Path:
    """EnC_tot over time of SelfEx (every run, their mean and its 95 % bootstrap band) against
    Type3 and Type2/Type5 (a pattern spends the same whatever the start: one run drawn).

    One legend, under both plots, off the data. Patterns whose lines coincide (Type2 and
    Type5 both spend 15 per interval) are told apart by their markers, set at staggered
    intervals, and their labels say which they coincide with.
    """
    fig, (per_interval, cumulative) = plt.subplots(1, 2, figsize=(12, 4.5))
    length = min(len(r["result"]["per_interval"]["energy"]) for r in selfex)
    energies = np.array([r["result"]["per_interval"]["energy"][:length] for r in selfex])
    t = np.arange(1, length + 1)
    if len(selfex) > 1:
        for i, row in enumerate(energies):
            label = "SelfEx, each run" if i == 0 else None
            per_interval.plot(t, row, color=SELFEX_COLOUR, alpha=0.2, linewidth=0.8, label=label)
            cumulative.plot(t, np.cumsum(row), color=SELFEX_COLOUR, alpha=0.2, linewidth=0.8)
    per_interval.plot(t, energies.mean(axis=0), color=SELFEX_COLOUR, linewidth=2.2, zorder=3,
                      label=selfex_label(len(selfex)))
    cumulative.plot(t, np.cumsum(energies, axis=1).mean(axis=0), color=SELFEX_COLOUR, linewidth=2.2, zorder=3)
    if len(selfex) > 1:
        for ax, series in ((per_interval, energies), (cumulative, np.cumsum(energies, axis=1))):
            band = [mean_interval(column) for column in series.T]
            ax.fill_between(t, [b.low for b in band], [b.high for b in band], color=SELFEX_COLOUR, alpha=0.25,
                            linewidth=0, zorder=2, label="95 % interval of the mean" if ax is per_interval else None)
    drawn: dict[str, np.ndarray] = {}
    every = max(1, length // 10)
    for offset, (name, style) in enumerate(PATTERN_STYLES.items()):
        if name not in patterns:
            continue
        series = np.asarray(patterns[name]["result"]["per_interval"]["energy"][:length], dtype=float)
        same = [other for other, values in drawn.items() if np.array_equal(values, series)]
        label = f"{name} (same line as {', '.join(same)})" if same else name
        drawn[name] = series
        tt = np.arange(1, len(series) + 1)
        marks = {"markevery": (offset * every // len(PATTERN_STYLES), every), "markersize": 6, "linewidth": 1.8}
        per_interval.plot(tt, series, label=label, **style, **marks)
        cumulative.plot(tt, np.cumsum(series), **style, **marks)
    per_interval.set_xlabel("interval")
    per_interval.set_ylabel("EnC_tot per interval")
    per_interval.set_title("Figure 7: energy per interval")
    cumulative.set_xlabel("interval")
    cumulative.set_ylabel("EnC_tot, cumulative")
    cumulative.set_title("energy consumed so far")
    for ax in (per_interval, cumulative):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    handles, labels = per_interval.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False,
               bbox_to_anchor=(0.5, -0.02))
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return save_figure(fig, path)


def paths_by_controller(path: Path, records: dict[str, Sequence[dict[str, Any]]], arena_size: float,
                        edge: float) -> Path:
    """One panel per controller: every run's centre path in the arena (a colour per run), walls in red."""
    columns = 4
    rows = -(-len(records) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 4.2 * rows), squeeze=False,
                             layout="constrained")
    for ax, (label, runs) in zip(axes.flat, records.items()):
        _draw_arena(ax, arena_size, edge)
        colours = plt.cm.tab10(np.linspace(0, 1, max(len(runs), 1), endpoint=False))
        for colour, record in zip(colours, runs):
            xz = centroid_xz(record) / edge
            ax.plot(xz[:, 0], xz[:, 1], color=colour, linewidth=1.0, alpha=0.85)
            ax.plot(*xz[-1], "o", color=colour, markersize=3)
            contact = np.flatnonzero(record["walls"]["contact"]) + 1
            if len(contact):
                ax.plot(xz[contact, 0], xz[contact, 1], "x", color=WALL_COLOUR, markersize=3, alpha=0.4)
        ax.plot(0, 0, "o", color="black", markersize=4)
        ax.set_title(f"{label}: {len(runs)} run{'s' if len(runs) > 1 else ''}", fontsize=10)
    for ax in list(axes.flat)[len(records):]:
        ax.set_visible(False)
    fig.suptitle("Paths of the creature's centre (dot: end, red x: a unit touches a wall)")
    return save_figure(fig, path)


MEASURE_NAMES = {"avg_delta_s": "avgΔS", "net_travel": "net travel"}


def plot_convergence(path: Path, result: dict[str, Any]) -> Path:
    """The best feasible mean against evaluations of a ``selfex fixed-mix`` result, ± its standard
    error over the starts, each evaluation's own mean, the other measure of the best, and the
    last quarter the stopping rule looked at."""
    curve = result["convergence"]
    objective = result["objective"]
    other = next(name for name in MEASURE_NAMES if name != objective)
    x = np.array([p["evaluation"] for p in curve])

    def column(name: str) -> np.ndarray:
        return np.array([np.nan if p[name] is None else p[name] for p in curve], dtype=float)

    best, se = column("best"), column("best_se")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.scatter(x, column("value"), s=6, color="0.7", label="each evaluation's mean")
    ax.fill_between(x, best - se, best + se, color=SELFEX_COLOUR, alpha=0.2, step="post",
                    label="± standard error over the starts")
    ax.step(x, best, where="post", color=SELFEX_COLOUR, label=f"best feasible mean {MEASURE_NAMES[objective]}")
    ax.step(x, column(f"best_{other}"), where="post", color="black", linestyle="--",
            label=f"its {MEASURE_NAMES[other]}")
    n = len(curve)
    ax.axvspan(n - math.ceil(n / 4), n, color="tab:orange", alpha=0.12, label="last quarter")
    ax.set_xlabel("evaluations (candidates, each over every start)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("cube edges per interval")
    ax.set_title(f"best fixed mix found ({result['mode']}, {len(result['starts'])} starts): "
                 f"{result['stop']['reason'].split(':')[0]} after {n}", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    return save_figure(fig, path)
