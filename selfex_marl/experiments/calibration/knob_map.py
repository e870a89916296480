"""``selfex calibrate --map``: how each knob of the physics family moves each pattern.

One knob at a time, from the given physics: every variant of :data:`KNOB_VARIANTS`
changes one field (or the two that belong together) and the five patterns are measured
from the same starts as the physics itself. For each variant and pattern the map
gives the mean avgΔS with its 95 % interval over the starts and the shift
``ln(mean / mean of the physics itself)``. Two summaries per variant say what the knob is
good for against Table 2: ``contrast`` (Type2's shift minus Type4's: positive moves the
paper's weakest pattern up against its best) and ``common`` (the patterns' mean shift:
a knob that moves all five alike changes the scale, not the ranking). A knob whose
every shift is inside the physics' own scatter over the starts does nothing measurable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.starts import StartCondition
from selfex_marl.experiments.calibration.constants import (
    PAPER_TARGETS,
    CalibrationPhysicsError,
    measure_over,
    start_conditions,
    summarise,
)
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.executor import Executor

_SOFT = (0.1, 1.0)
_HARD_IMPEDANCE = (0.99, 0.999, 0.001, 0.5, 2.0)
_SOFT_IMPEDANCE = (0.5, 0.95, 0.001, 0.5, 2.0)

KNOB_VARIANTS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("joint", "twist (rotation about X only)", {"joint": "twist"}),
    ("joint", "universal, second axis Z", {"joint": "universal", "universal_axis": "Z"}),
    ("joint", "universal, second axis Y", {"joint": "universal", "universal_axis": "Y"}),
    ("bend_limit", "10°", {"bend_limit": 10.0}),
    ("bend_limit", "20°", {"bend_limit": 20.0}),
    ("joint_stiffness", "1", {"joint_stiffness": 1.0}),
    ("joint_stiffness", "10", {"joint_stiffness": 10.0}),
    ("floor_solref", "soft: 0.1 s", {"floor_solref": _SOFT}),
    ("floor_solref", "bouncy: damping ratio 0.3", {"floor_solref": (0.02, 0.3)}),
    ("floor_solimp", "hard: 0.99", {"floor_solimp": _HARD_IMPEDANCE}),
    ("floor_solimp", "soft: 0.5", {"floor_solimp": _SOFT_IMPEDANCE}),
    ("cube_solref", "soft: 0.1 s", {"cube_solref": _SOFT}),
    ("cube_solimp", "hard: 0.99", {"cube_solimp": _HARD_IMPEDANCE}),
    ("condim", "4: torsional friction", {"condim": 4}),
    ("condim", "6: torsional and rolling", {"condim": 6}),
    ("cone", "elliptic", {"cone": "elliptic"}),
    ("impratio", "5 (elliptic cone)", {"cone": "elliptic", "impratio": 5.0}),
    ("noslip_iterations", "4", {"noslip_iterations": 4}),
    ("scale_friction", "0.5", {"scale_friction": 0.5}),
    ("timestep", "0.01 s", {"timestep": 0.01}),
    ("timestep", "0.02 s, contacts 0.04 s", {"timestep": 0.02, "floor_solref": (0.04, 1.0),
                                              "cube_solref": (0.04, 1.0)}),
    ("integrator", "Euler", {"integrator": "Euler"}),
    ("force_scale", "× 0.75", {"force_scale": 0.75}),
    ("force_scale", "× 1.25", {"force_scale": 1.25}),
    ("friction", "× 0.5", {"friction": 0.5}),
    ("floor_friction", "× 0.6", {"floor_friction": 0.6}),
    ("floor_friction", "× 1.4", {"floor_friction": 1.4}),
    ("joint_damping", "× 0.1", {"joint_damping": 0.1}),
    ("viscosity", "× 0.2", {"viscosity": 0.2}),
)
"""``(knob, value, fields)``: each one variant of the physics. A float field named in
:data:`_SCALED` is a factor on the physics' own value; any other value replaces it."""

_SCALED = frozenset({"force_scale", "friction", "floor_friction", "joint_damping", "viscosity"})


def variant_physics(physics: CreatureConfig, fields: Mapping[str, Any]) -> CreatureConfig:
    """``physics`` with one variant's ``fields`` (the scaled constants multiplied, the rest set).

    Raises:
        ConfigError: the variant is not a valid physics on this base (e.g. a bend limit on a twist joint).
    """
    return replace(physics, **{name: getattr(physics, name) * value if name in _SCALED else value
                               for name, value in fields.items()})


def _measure(physics: CreatureConfig, intervals: int, starts: Sequence[StartCondition], seed: int,
             executor: Executor | None) -> list[dict[str, float]] | str:
    """Each pattern from each start (:func:`~selfex_marl.experiments.calibration.constants.measure_over`); a blow-up's message instead."""
    try:
        return measure_over(physics, intervals, starts, seed, executor)
    except CalibrationPhysicsError as exc:
        return str(exc)


def shifts(summary: Mapping[str, Any], base: Mapping[str, Any]) -> dict[str, float]:
    """Each pattern's ``ln(mean / base mean)``: how far a variant moved it (a pattern that
    stops dead in either counts at 1e-3 edges per interval)."""
    return {name: math.log(max(summary["patterns"][name]["mean"], 1e-3) / max(base["patterns"][name]["mean"], 1e-3))
            for name in PATTERN_NAMES}


def knob_map(physics: CreatureConfig, conditions: int = 3, intervals: int = 25, seed: int = 0,
             executor: Executor | None = None,
             variants: Sequence[tuple[str, str, Mapping[str, Any]]] = KNOB_VARIANTS,
             progress: Any = None) -> dict[str, Any]:
    """Measures ``physics`` and each of ``variants`` over the same starts (the plain one first).

    Args:
        progress: called with each finished row (``print``-like callbacks, a tqdm's ``write``).

    Returns:
        ``{"settings", "base": summary, "rows": [{"knob", "value", "fields", "summary",
        "shift", "contrast", "common", "measurable"} or {"knob", "value", "fields",
        "physics_error"} or {"knob", "value", "fields", "invalid"}]}``; ``measurable`` is
        whether some pattern's mean left the physics' own 95 % interval.

    Raises:
        ValueError: ``conditions`` or ``intervals`` < 1.
        CalibrationPhysicsError: the physics itself blew up.
    """
    if intervals < 1:
        raise ValueError(f"intervals must be >= 1, got {intervals}")
    starts = start_conditions(conditions, seed, physics.n_units)
    measured = _measure(physics, intervals, starts, seed, executor)
    if isinstance(measured, str):
        raise CalibrationPhysicsError(f"the physics itself: {measured}")
    base = summarise(measured, PAPER_TARGETS)
    rows = []
    for knob, value, fields in variants:
        row: dict[str, Any] = {"knob": knob, "value": value, "fields": {k: v for k, v in fields.items()}}
        try:
            candidate = variant_physics(physics, fields)
        except ValueError as exc:  # ConfigError: not a physics on this base
            row["invalid"] = str(exc)
        else:
            measured = _measure(candidate, intervals, starts, seed, executor)
            if isinstance(measured, str):
                row["physics_error"] = measured
            else:
                summary = summarise(measured, PAPER_TARGETS)
                shift = shifts(summary, base)
                row.update(summary=summary, shift=shift, contrast=shift["Type2"] - shift["Type4"],
                           common=sum(shift.values()) / len(shift), measurable=_left_interval(summary, base))
        rows.append(row)
        if progress is not None:
            progress(format_row(row))
    return {"settings": {"conditions": conditions, "intervals": intervals, "seed": seed}, "base": base, "rows": rows}


def _left_interval(summary: Mapping[str, Any], base: Mapping[str, Any]) -> bool:
    """Whether some pattern's mean is outside the base's 95 % interval (its mean, from one start)."""
    for name in PATTERN_NAMES:
        own = base["patterns"][name]
        low, high = (own["interval"]["low"], own["interval"]["high"]) if "interval" in own else (own["mean"],) * 2
        if not low <= summary["patterns"][name]["mean"] <= high:
            return True
    return False


def _tau(summary: Mapping[str, Any]) -> str:
    tau = summary["kendall_tau"]
    return "undefined" if tau is None else f"{tau:+.2f}"


def format_row(row: Mapping[str, Any]) -> str:
    """One variant as a markdown table row (see :func:`format_map`)."""
    head = f"| {row['knob']} | {row['value']} |"
    if "summary" not in row:
        why = "invalid here" if "invalid" in row else "blew up"
        return head + f" {why} |" + " |" * (len(PATTERN_NAMES) + 2)
    cells = " | ".join(f"{row['summary']['patterns'][n]['mean']:.3f} ({math.expm1(row['shift'][n]):+.0%})"
                       for n in PATTERN_NAMES)
    flag = "" if row["measurable"] else " (inside the scatter)"
    return f"{head} {cells} | {_tau(row['summary'])} | {row['contrast']:+.2f} | {row['common']:+.2f}{flag} |"


def format_map(result: Mapping[str, Any]) -> str:
    """The map as a markdown table: each pattern's mean (change against the physics itself),
    τ against Table 2, the Type2-against-Type4 contrast and the common shift (log units)."""
    base = result["base"]
    settings = result["settings"]
    names = " | ".join(PATTERN_NAMES)
    lines = [f"{settings['conditions']} starts x {settings['intervals']} intervals, seed {settings['seed']}", "",
             f"| knob | value | {names} | τ | Type2 − Type4 | common |",
             "|---|---|" + "---:|" * (len(PATTERN_NAMES) + 3),
             "| (the physics itself) | | " + " | ".join(f"{base['patterns'][n]['mean']:.3f}" for n in PATTERN_NAMES)
             + f" | {_tau(base)} | | |",
             "| Table 2 | | " + " | ".join(f"{PAPER_TARGETS[n]:.2f}" for n in PATTERN_NAMES) + " | +1.00 | | |"]
    lines += [format_row(row) for row in result["rows"]]
    return "\n".join(lines)
