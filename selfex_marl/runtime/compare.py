"""Two runs of one episode compared bit for bit: what differs first, and where.

The decentralisation kit (:mod:`selfex_marl.testing`) compares its runs with
:func:`first_difference`, and so does ``selfex run --transport tcp --verify``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from selfex_marl.envs.creature_model import unit_name
from selfex_marl.runtime.result import EpisodeResult

_AXES = "xyz"


def _first_in_positions(a: EpisodeResult, b: EpisodeResult) -> tuple[int, str] | None:
    for step, (x, y) in enumerate(zip(a.positions, b.positions)):
        if x.tobytes() != y.tobytes():
            gap = np.abs(x - y) if x.shape == y.shape else np.ones((1, 1))  # the bodies are coupled: the largest
            unit, axis = (int(i) for i in np.unravel_index(np.argmax(np.nan_to_num(gap, nan=np.inf)), gap.shape))
            interval, phase = max(0, step - 1) // 2, "PN"[max(0, step - 1) % 2]
            return interval, (f"{unit_name(unit)}'s position after phase {phase}, "
                              f"{_AXES[axis]}: {float(x[unit, axis])!r} vs {float(y[unit, axis])!r}")
    if len(a.positions) != len(b.positions):
        return max(0, min(len(a.positions), len(b.positions)) - 1) // 2, "the number of steps"
    return None


def _first_field(x: Mapping[str, Any], y: Mapping[str, Any]) -> str:
    name = next((k for k in {**x, **y} if x.get(k) != y.get(k)), "?")
    return f"{name}: {x.get(name)!r} vs {y.get(name)!r}"


def _first_in_traffic(a: EpisodeResult, b: EpisodeResult) -> tuple[int, str] | None:
    for i, (x, y) in enumerate(zip(a.traffic, b.traffic)):
        if x.to_bytes() != y.to_bytes():
            return x.interval, (f"message {i}, {x.sender}'s {x.TYPE} to {x.receiver}, "  # type: ignore[attr-defined]
                                f"{_first_field(x.to_dict(), y.to_dict())}")
    if len(a.traffic) != len(b.traffic):
        extra = (a.traffic or b.traffic)[min(len(a.traffic), len(b.traffic)):][0]
        return extra.interval, (f"message {min(len(a.traffic), len(b.traffic))} ({extra.sender}'s "  # type: ignore[attr-defined]
                                f"{extra.TYPE}) is in one run only ({len(a.traffic)} vs {len(b.traffic)} messages)")
    return None


def _first_in_reports(a: EpisodeResult, b: EpisodeResult) -> tuple[int, str] | None:
    for interval, (x, y) in enumerate(zip(a.reports, b.reports)):
        for unit in sorted({*x, *y}, key=lambda u: (len(u), u)):
            if x.get(unit) != y.get(unit):
                fx = _report_fields(x.get(unit))
                return interval, f"{unit}'s interval report, {_first_field(fx, _report_fields(y.get(unit)))}"
    if len(a.reports) != len(b.reports):
        return min(len(a.reports), len(b.reports)), "the number of interval reports"
    return None


def _report_fields(report: object) -> dict[str, Any]:
    return {} if report is None else {name: getattr(report, name) for name in report.__slots__}  # type: ignore[attr-defined]


def _first_in_measures(a: EpisodeResult, b: EpisodeResult) -> tuple[int, str] | None:
    x, y = a.to_json(), b.to_json()
    for name in ("energy", "avg_delta_s"):
        for interval, (u, v) in enumerate(zip(x["per_interval"][name], y["per_interval"][name])):
            if u != v:
                return interval, f"the creature's {name}: {u!r} vs {v!r}"
    if json.dumps(x) != json.dumps(y):
        return a.metrics.intervals, f"the measures, {_first_field(x, y)}"
    return None


_ASPECTS = (("the trajectories", _first_in_positions), ("the messages", _first_in_traffic),
            ("the interval reports", _first_in_reports), ("the measures (to_json)", _first_in_measures))
"""What two runs are compared on; within one interval, in the order things happen."""


def first_difference(a: EpisodeResult, b: EpisodeResult) -> str | None:
    """What differs between two runs and where first, or None when they agree bit for bit.

    Compares the trajectories, the messages, the interval reports and the measures; names
    every aspect that differs, then the earliest difference (its interval, and the unit, the
    message or the measure there), e.g. ``the messages; the first difference at interval 0:
    message 3, unit_1's Phase to unit_2, phase: 0.5 vs 0.25``.
    """
    found = [(first, order, aspect) for order, (aspect, find) in enumerate(_ASPECTS)
             if (first := find(a, b)) is not None]
    if not found:
        return None
    (interval, where), _, _ = min(found, key=lambda item: (item[0][0], item[1]))
    return f"{', '.join(aspect for _, _, aspect in found)}; the first difference at interval {interval}: {where}"
