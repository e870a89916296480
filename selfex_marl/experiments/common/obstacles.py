"""Obstacle avoidance, measured: wall contacts, time at the walls, intervals stuck there.

The paper shows obstacle avoidance with one picture (Figure 6: "the creature manage[s]
to step back from walls"). We count it instead, for any run:

* a *contact step* is an environment step (one clock phase) after which at least one
  unit geom touches a wall geom (the engine's contact list, read after the step);
* an interval is *touching* if either of its two steps is a contact step, and *at the
  wall* if it is touching or some unit ends one of its steps within ``near`` (default
  one cube edge) of a wall;
* an interval is *stuck* if it is at the wall and its avgΔS is below a threshold;
* a *visit* is a maximal run of consecutive at-the-wall intervals; an *escape* is a visit
  that ends before the episode does (the creature stepped back from the wall);
* an *outside step* ends with a unit's centre past a wall's inner face (it went through
  or over a wall: a physics problem, never avoidance); such steps are not at the wall.

Why phase ends only: the environment runs a phase of physics at once, so
an observer sees the world at phase ends. A touch that starts and ends inside one phase
is missed; the "within one edge" test catches most of those.

The pure functions (:func:`stuck_intervals`, :func:`flag_runs`, :func:`summarise`) carry
the definitions; :class:`WallContactObserver` only gathers the flags from the physics.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime import EpisodeObserver

OUTSIDE = -0.5
"""A clearance below this (cube edges) puts a unit's centre past a wall's inner face."""
SMALL_ARENA_MARGIN = 6.0
"""The small arena's walls are this many cube edges from the straight chain's ends: the arena of 24
edges that ``selfex --physics arena_size=24 walls`` ran at 10 cubes (``docs/selfex.md``)."""


def small_arena(physics: Any) -> float:
    """The side of the small arena for ``physics``'s creature (a
    :class:`~selfex_marl.config.CreatureConfig`): the straight chain's length (as the config measures
    it) plus :data:`SMALL_ARENA_MARGIN` edges either side; 24 edges for 10 cubes."""
    chain = physics.n_units * physics.cube_edge * (1 + physics.gap_fraction)
    return round(chain + 2 * SMALL_ARENA_MARGIN * physics.cube_edge, 6)


def at_wall_share(record: dict[str, Any], edge: float) -> float | None:
    """The share of a run's finished intervals spent at a wall (:func:`summarise`'s ``at_wall``), from
    its run file's ``walls`` and per-interval avgΔS (None: no interval finished)."""
    per_interval = [v / edge for v in record["result"]["per_interval"]["avg_delta_s"]]
    if not per_interval:
        return None
    walls = record["walls"]
    return summarise(walls["contact"], walls["clearance"], per_interval, 0.0)["at_wall_intervals"] / len(per_interval)


class WallContactObserver(EpisodeObserver):
    """Records, after every env step, whether a unit touches a wall and how close the chain is.

    Attributes:
        contact: per step, whether at least one unit geom touches a wall geom.
        units_in_contact: per step, how many units touch a wall.
        clearance: per step, the smallest distance from a unit's surface to a wall's inner
            face, approximated as the centre's distance minus half an edge (cube edges).
    """

    def __init__(self) -> None:
        self.contact: list[bool] = []
        self.units_in_contact: list[int] = []
        self.clearance: list[float] = []

    def on_reset(self, env: CreatureEnv) -> None:
        self._wall_contacts = env.engine.wall_contacts
        self._half = env.config.arena_half
        self._edge = env.config.cube_edge
        self.contact.clear()
        self.units_in_contact.clear()
        self.clearance.clear()

    def on_step(self, env: CreatureEnv, infos: dict[str, dict[str, Any]]) -> None:
        touching = {unit for unit, _ in self._wall_contacts()[1]}
        self.contact.append(bool(touching))
        self.units_in_contact.append(len(touching))
        xy = env.unit_positions()[:, :2]
        gap = self._half - np.abs(xy)  # centre to the wall face, along x and y (the arena is centred)
        self.clearance.append(float((gap.min() - self._edge / 2) / self._edge))


def flag_runs(flags: Sequence[bool]) -> list[tuple[int, int]]:
    """Returns the maximal runs of True as ``(start, stop)`` index pairs, ``stop`` exclusive.

    >>> flag_runs([False, True, True, False, True])
    [(1, 3), (4, 5)]
    """
    runs: list[tuple[int, int]] = []
    start: int | None = None
    for i, flag in enumerate(flags):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            runs.append((start, i))
            start = None
    if start is not None:
        runs.append((start, len(flags)))
    return runs


def stuck_intervals(at_wall: Sequence[bool], delta_s: Sequence[float], threshold: float) -> list[bool]:
    """Marks the intervals spent stuck against a wall: at the wall and ΔS below ``threshold``.

    Raises:
        ValueError: the two sequences differ in length.
    """
    if len(at_wall) != len(delta_s):
        raise ValueError(f"{len(at_wall)} wall flags but {len(delta_s)} ΔS values")
    return [bool(wall) and float(ds) < threshold for wall, ds in zip(at_wall, delta_s)]


def interval_flags(step_flags: Sequence[bool], intervals: int) -> list[bool]:
    """Folds per-step flags (P, N, P, N, ...) into per-interval flags: True if either step is."""
    return [bool(step_flags[2 * t]) or bool(step_flags[2 * t + 1]) for t in range(intervals)]


def summarise(
    contact: Sequence[bool], clearance: Sequence[float], avg_delta_s: Sequence[float],
    threshold: float, near: float = 1.0,
) -> dict[str, Any]:
    """Obstacle measures of one run (definitions in the module docstring).

    Args:
        contact: per env step, whether a unit touched a wall.
        clearance: per env step, the chain's smallest distance to a wall (cube edges).
        avg_delta_s: per finished interval, the creature's avgΔS (cube edges).
        threshold: avgΔS below this, at the wall, is stuck (cube edges).
        near: a unit closer than this to a wall puts the interval at the wall (cube edges).

    Returns:
        counts (``contact_steps``, ``outside_steps``, ``contact_intervals``, ``at_wall_intervals``,
        ``stuck_intervals``, ``longest_stuck``, ``visits``, ``escapes``), the first
        contact's interval (or None), and the per-interval flags.
    """
    intervals = len(avg_delta_s)
    steps = 2 * intervals  # steps of an unfinished last interval are left out
    if len(contact) < steps or len(clearance) < steps:
        raise ValueError(f"{intervals} intervals need {steps} steps of flags, got {len(contact)}/{len(clearance)}")
    touching = interval_flags(contact[:steps], intervals)
    close = interval_flags([OUTSIDE <= c <= near for c in clearance[:steps]], intervals)
    at_wall = [t or c for t, c in zip(touching, close)]
    stuck = stuck_intervals(at_wall, avg_delta_s, threshold)
    visits = flag_runs(at_wall)
    stuck_runs = flag_runs(stuck)
    return {
        "contact_steps": int(sum(bool(c) for c in contact[:steps])),
        "outside_steps": int(sum(c < OUTSIDE for c in clearance[:steps])),
        "contact_intervals": int(sum(touching)),
        "at_wall_intervals": int(sum(at_wall)),
        "stuck_intervals": int(sum(stuck)),
        "longest_stuck": max((stop - start for start, stop in stuck_runs), default=0),
        "visits": len(visits),
        "escapes": sum(1 for _, stop in visits if stop < intervals),
        "first_contact_interval": next((t for t, flag in enumerate(touching) if flag), None),
        "flags": {"touching": touching, "at_wall": at_wall, "stuck": stuck},
    }
