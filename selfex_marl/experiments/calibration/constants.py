"""``selfex calibrate``: search the physics constants against Table 2's pattern rows.

The paper ran its creature in jinngine and gives none of its physics constants, so this
project searches for MuJoCo constants under which the five pre-coded patterns of Table 1
move the creature by about Table 2's amounts (avgΔS 0.26, 0.21, 0.21, 0.33, 0.25 cube
edges per interval). This module is the study: :class:`Settings` (how constants are
scored), :func:`calibrate` (the search, resumable) and :func:`evaluate` (one set of
constants); :mod:`~selfex_marl.experiments.calibration.report` formats what they return.

Why optuna: it is a well-kept, widely used library for exactly this kind of black-box
search over a few continuous constants; its TPE sampler spends the budget where the fit
is good instead of on a fixed grid, which matters on the rough, stick-slip landscape here
(the measures jump when a force crosses a friction or tipping threshold, see
``docs/calibration.md``); a seeded sampler makes the search reproducible; and its own
storage (``sqlite:///calibration.db``) keeps every trial on disk, so an interrupted or
too-short search resumes where it stopped by rerunning the same command
(``load_if_exists``) instead of starting over.

What is searched (:data:`SEARCH_SPACE`) and what is not:

* ``force_scale``, ``friction``, ``floor_friction``, ``joint_damping`` and ``viscosity``
  are searched.
* ``cube_mass`` stays at 1 kg: with gravity fixed, the motion depends on the force only
  through the acceleration ``F/m`` it gives (and on friction only through the ratio of a
  force to the weight ``m g``), so scaling the mass and ``force_scale`` together changes
  nothing but the joint damping's relative size; searching both would make a ridge of
  equally good points, not a better fit.
* ``timestep`` stays at its default: it is a numerical setting, and a calibration that
  only held at one step size would be fitting an integration artefact. It must anyway
  divide ``t_eval / 2``; ``docs/calibration.md`` records how the result moves when the
  step is halved.

The objective (:func:`calibration_error`) is the mean squared log ratio of measured to
target avgΔS: a pattern twice too mobile costs as much as one half as mobile, and the
five patterns weigh the same whatever their target's size. A trial whose physics blows
up (the environment's ``physics_error``) scores :data:`PHYSICS_ERROR_PENALTY` rather
than stopping the search.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import optuna

from selfex_marl.config import CreatureConfig, settings_changes
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.envs.starts import PLAIN_START, StartCondition, draw_start
from selfex_marl.experiments.calibration.report import best_report
from selfex_marl.experiments.common.paper import TABLE_2
from selfex_marl.experiments.common.statistics import kendall_tau, mean_interval
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.provenance import check_study_versions
from selfex_marl.runtime.pattern_play import PatternBlowUp, play_pattern
from selfex_marl.runtime.executor import Executor

PAPER_TARGETS: dict[str, float] = {name: TABLE_2[name]["avg_delta_s"] for name in PATTERN_NAMES}
"""Table 2's avgΔS of each pre-coded pattern (cube edges per interval): what we fit."""

ERROR_FLOOR = 1e-3
"""avgΔS below this (cube edges) counts as this in the log ratio, so a creature that does
not move at all costs a large but finite error instead of ``inf``."""

PHYSICS_ERROR_PENALTY = 100.0
"""Objective of a trial whose physics blew up; far above any finite fit (a factor of
1000 off on every pattern, the floor's worst case, gives ``ln(1000)^2 ≈ 48``)."""

DEFAULT_STORAGE = "sqlite:///calibration.db"
DEFAULT_STUDY_NAME = "table2"


@dataclass(frozen=True)
class SearchRange:
    """The range searched for one :class:`~selfex_marl.config.CreatureConfig` field."""

    name: str
    """The physics field."""
    low: float
    """Lower bound (inclusive)."""
    high: float
    """Upper bound (inclusive)."""
    log: bool = False
    """Sample on a log scale (for constants whose effect goes with their order of magnitude)."""
    why: str = ""
    """Why this range."""
    choices: tuple = ()
    """A categorical field's values (``low`` and ``high`` are then their least and greatest)."""

    def suggest(self, trial: optuna.Trial) -> float:
        """Returns optuna's suggestion for this field in ``trial``."""
        if self.choices:
            return trial.suggest_categorical(self.name, self.choices)
        return trial.suggest_float(self.name, self.low, self.high, log=self.log)

    def contains(self, value: float) -> bool:
        """Whether ``value`` lies in the range (is one of the choices)."""
        return value in self.choices if self.choices else self.low <= value <= self.high


SEARCH_SPACE: tuple[SearchRange, ...] = (
    SearchRange(
        "force_scale", 12.0, 22.0,
        why="newtons per unit of force; the cube weighs m g = 9.81 N, and Type1's arch needs "
            "a +Y force above the weight",
    ),
    SearchRange(
        "friction", 0.2, 1.5,
        why="cube-cube friction: how the faces of bent neighbours slide on each other",
    ),
    SearchRange(
        "floor_friction", 0.8, 2.0,
        why="cube-floor (and wall) friction, used whatever the cubes' own (the floor's "
            "priority); below ~0.8 the patterns skate (Type5 two or more times Table 2), and "
            "near μ m g ≈ force_scale a push on the floor sticks while a lifted cube still moves",
    ),
    SearchRange(
        "joint_damping", 0.01, 3.0, log=True,
        why="damping of neighbours' relative rotation (N·m·s/rad), from barely to strongly",
    ),
    SearchRange(
        "viscosity", 0.2, 3.0, log=True,
        why="drag of the medium (MuJoCo option.viscosity); it smooths the stick-slip and "
            "tipping jumps",
    ),
)
"""The constants searched, with their ranges. ``cube_mass`` and ``timestep`` are fixed
(see the module docstring)."""

BULLET_SEARCH_SPACE: tuple[SearchRange, ...] = (
    SearchRange("bullet_restitution", 0.0, 0.5, why="how much a contact bounces (0: not at all, as MuJoCo's)"),
    SearchRange("bullet_linear_damping", 0.0, 0.3, why="Bullet's own velocity damping, besides the viscosity"),
    SearchRange("bullet_angular_damping", 0.0, 0.3, why="Bullet's own spin damping, besides the viscosity"),
    SearchRange("bullet_solver_iterations", 10, 150, choices=(10, 50, 150),
                why="iterations of the sequential-impulse solver: how hard a contact is at a step"),
    SearchRange("timestep", 0.005, 0.02, choices=(0.005, 0.01, 0.02),
                why="jinngine ran at tens of milliseconds; Bullet's hard contacts stay stable there"),
    SearchRange("torsional_friction", 0.001, 0.1, log=True, why="spinning friction on the floor (condim 4 and 6)"),
    SearchRange("rolling_friction", 1e-5, 0.01, log=True, why="rolling friction on the floor (condim 6)"),
)
"""What a Bullet calibration searches besides :data:`SEARCH_SPACE`: Bullet's own knobs,
the time step (on Bullet it is a physical reading, the paper's engine's step, not only a
numerical setting), and the floor's spinning and rolling friction where ``condim`` turns
them on."""


def search_space(physics: CreatureConfig) -> tuple[SearchRange, ...]:
    """The fields a calibration of ``physics`` searches: :data:`SEARCH_SPACE`, and on the
    Bullet engine :data:`BULLET_SEARCH_SPACE` less the friction ``condim`` leaves off."""
    if physics.engine != "bullet":
        return SEARCH_SPACE
    off = {"torsional_friction"} if physics.condim < 4 else set()
    off |= {"rolling_friction"} if physics.condim < 6 else set()
    return SEARCH_SPACE + tuple(r for r in BULLET_SEARCH_SPACE if r.name not in off)


DEFAULT_CONDITIONS = 3
"""Starting conditions a trial is scored over by default (the first is the plain start)."""

_NOT_MEASURED = ("max_intervals", "reward")
"""Physics fields that do not change avgΔS: the episode length (``intervals`` sets it) and the reward."""


@dataclass(frozen=True)
class Settings:
    """How a calibration scores a set of constants: ``selfex calibrate``'s options (each field's
    docstring, first paragraph, is its ``--help``).

    Raises:
        ValueError: naming the first setting out of range.
    """

    intervals: int = 25
    """Intervals per pattern and start."""
    conditions: int = DEFAULT_CONDITIONS
    """Starts each trial is scored over, the plain one first.

    A trial: a set of constants, searched or evaluated."""
    seed: int = 0
    """Seeds the sampler, the jittered starts and the environment."""
    plain: bool = True
    """Whether the first start is the plain one (else every start is drawn)."""

    def __post_init__(self) -> None:
        for name, low in (("intervals", 1), ("conditions", 1), ("seed", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")

    def starts(self, n_units: int) -> tuple[StartCondition, ...]:
        """The starts a score is the mean over (:func:`start_conditions`)."""
        return start_conditions(self.conditions, self.seed, n_units, self.plain)

    def stored(self, physics: CreatureConfig) -> dict[str, Any]:
        """What, besides the searched constants, determines a score: a study records it, and a
        resumed one must match it (``"config"``: the fixed physics fields, as JSON gives them back)."""
        searched = {r.name for r in search_space(physics)}
        fixed = {k: v for k, v in asdict(physics).items() if k not in searched and k not in _NOT_MEASURED}
        stored = {"intervals": self.intervals, "seed": self.seed, "conditions": self.conditions,
                  "config": json.loads(json.dumps(fixed))}
        return stored if self.plain else {**stored, "plain": False}


def start_conditions(count: int, seed: int, n_units: int, plain: bool = True) -> tuple[StartCondition, ...]:
    """Returns ``count`` starts: the plain one, then ``count - 1`` drawn from ``seed``;
    without ``plain``, ``count`` drawn ones (starts a search that began from the plain one
    never saw, for a seed it did not use).

    Raises:
        ValueError: ``count`` < 1.
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    rng = np.random.default_rng([seed, 12])
    drawn = tuple(draw_start(rng, n_units) for _ in range(count - 1 if plain else count))
    return (PLAIN_START, *drawn) if plain else drawn


class CalibrationPhysicsError(RuntimeError):
    """The physics blew up while a pattern was measured."""


def calibration_error(
    measured: Mapping[str, float], targets: Mapping[str, float], floor: float = ERROR_FLOOR,
) -> float:
    """Returns the mean squared log ratio of measured to target avgΔS.

    ``E = mean_p (ln(max(measured_p, floor) / max(target_p, floor)))^2`` over the patterns
    of ``targets``. It is 0 exactly when every pattern matches, symmetric in over- and
    under-shooting by the same factor, and grows monotonically with each pattern's
    mismatch factor. Values below ``floor`` count as ``floor``.

    Raises:
        ValueError: ``targets`` is empty, a pattern of ``targets`` is missing from
            ``measured``, or a value is negative or not finite.
    """
    if not targets:
        raise ValueError("no targets to compare with")
    missing = sorted(set(targets) - set(measured))
    if missing:
        raise ValueError(f"measured has no value for pattern(s) {missing}")
    total = 0.0
    for name, target in targets.items():
        value = measured[name]
        for what, number in (("measured", value), ("target", target)):
            if not (math.isfinite(number) and number >= 0):
                raise ValueError(f"{what} avgΔS of {name} is {number!r}; expected a finite value >= 0")
        total += math.log(max(value, floor) / max(target, floor)) ** 2
    return total / len(targets)


def relative_errors(measured: Mapping[str, float], targets: Mapping[str, float]) -> dict[str, float]:
    """Returns ``(measured - target) / target`` per pattern of ``targets`` (0.1 = 10% too mobile).

    Raises:
        ValueError: a pattern of ``targets`` is missing from ``measured``, or a target is 0.
    """
    missing = sorted(set(targets) - set(measured))
    if missing:
        raise ValueError(f"measured has no value for pattern(s) {missing}")
    out = {}
    for name, target in targets.items():
        if target == 0:
            raise ValueError(f"target of {name} is 0: a relative error is undefined")
        out[name] = (measured[name] - target) / target
    return out


def measure_patterns(
    physics: CreatureConfig, intervals: int, condition: StartCondition = PLAIN_START, seed: int = 0,
    names: Sequence[str] = PATTERN_NAMES,
) -> dict[str, float]:
    """Plays each pattern of ``names`` (default: all five) for ``intervals`` intervals from
    ``condition``; returns its avgΔS.

    avgΔS is the paper's: each unit's distance between its centre at the start and at the
    end of an interval, averaged over units and intervals (cube edges). From the plain
    start it is exactly ``selfex baselines``' number.

    Raises:
        CalibrationPhysicsError: the physics blew up in some pattern (the message names it).
    """
    physics = replace(physics, max_intervals=intervals)
    env = CreatureEnv(physics)
    measured = {}
    try:
        for name in names:
            moved = sum(float(interval.delta_s.mean())
                        for interval in play_pattern(env, name, seed=seed, options={"start": condition}))
            measured[name] = moved / intervals / physics.cube_edge
    except PatternBlowUp as exc:
        raise CalibrationPhysicsError(str(exc)) from None
    finally:
        env.close()
    return measured


def measure_over(
    physics: CreatureConfig, intervals: int, conditions: Sequence[StartCondition], seed: int = 0,
    executor: Executor | None = None,
) -> list[dict[str, float]]:
    """:func:`measure_patterns` from each of ``conditions``, in order.

    Args:
        executor: measures every (start, pattern) episode at once, one task each (same
            values); None measures them here, one after another.
    """
    if executor is None:
        return [measure_patterns(physics, intervals, condition, seed) for condition in conditions]
    futures = [executor.submit(measure_patterns, physics, intervals, condition, seed, (name,))
               for condition in conditions for name in PATTERN_NAMES]
    per_condition: list[dict[str, float]] = [{} for _ in conditions]
    for k, future in enumerate(futures):
        per_condition[k // len(PATTERN_NAMES)].update(future.result())
    return per_condition


def robust_error(per_condition: Sequence[Mapping[str, float]], targets: Mapping[str, float]) -> float:
    """Mean of :func:`calibration_error` over the starting conditions.

    It is the mean squared log ratio over every (pattern, start) pair, so it grows both
    when a pattern is off on average and when it scatters from one start to the next.
    """
    return sum(calibration_error(m, targets) for m in per_condition) / len(per_condition)


def summarise(per_condition: Sequence[Mapping[str, float]], targets: Mapping[str, float] = PAPER_TARGETS) -> dict[str, Any]:
    """Per-pattern mean, range, relative and log error over the starts, and the ranking.

    Returns:
        ``{"error", "max_relative_error", "kendall_tau", "patterns": {name: {"mean", "min",
        "max", "interval", "target", "relative_error", "log_error"}}, "per_condition"}``;
        ``interval`` is the mean's 95 % bootstrap interval over the starts (none from one
        start); ``log_error`` is ``|ln(mean / target)|``; ``max_relative_error`` the largest
        ``|relative_error|``; ``kendall_tau`` is None when every pattern moved the same.
    """
    means = {name: float(np.mean([m[name] for m in per_condition])) for name in targets}
    relative = relative_errors(means, targets)
    patterns = {}
    for name, target in targets.items():
        values = [m[name] for m in per_condition]
        patterns[name] = {
            "mean": means[name], "min": float(min(values)), "max": float(max(values)), "target": target,
            **({"interval": mean_interval(values).as_dict()} if len(values) > 1 else {}),
            "relative_error": relative[name],
            "log_error": abs(math.log(max(means[name], ERROR_FLOOR) / target)),
        }
    names = list(targets)
    try:
        tau: float | None = kendall_tau([means[n] for n in names], [targets[n] for n in names])
    except ValueError:  # every pattern moved the same: no ranking
        tau = None
    return {
        "error": robust_error(per_condition, targets),
        "max_relative_error": max(abs(r) for r in relative.values()),
        "kendall_tau": tau,
        "patterns": patterns,
        "per_condition": [dict(m) for m in per_condition],
    }


def make_objective(physics: CreatureConfig, settings: Settings, executor: Executor | None = None):
    """Returns the optuna objective: :func:`robust_error` of a trial's constants (the rest from
    ``physics``) over the starts of ``settings``.

    Each trial stores its summary (:func:`summarise`: per-pattern mean and range,
    errors, Kendall τ) as the user attribute ``summary``, so the report needs no rerun.
    A physics blow-up stores ``physics_error`` and scores :data:`PHYSICS_ERROR_PENALTY`.
    """

    starts = settings.starts(physics.n_units)
    space = search_space(physics)

    def objective(trial: optuna.Trial) -> float:
        params = {r.name: r.suggest(trial) for r in space}
        try:
            per_condition = measure_over(replace(physics, **params), settings.intervals, starts, settings.seed,
                                         executor)
        except CalibrationPhysicsError as exc:
            trial.set_user_attr("physics_error", str(exc))
            return PHYSICS_ERROR_PENALTY
        summary = summarise(per_condition)
        trial.set_user_attr("summary", summary)
        return summary["error"]

    return objective


def run_study(
    trials: int,
    storage: str | optuna.storages.BaseStorage | None,
    physics: CreatureConfig,
    settings: Settings,
    executor: Executor | None = None,
    *,
    study_name: str = DEFAULT_STUDY_NAME,
    callbacks: Sequence = (),
    holds_lock: bool = False,
    allow_version_mix: bool = False,
) -> optuna.Study:
    """Runs ``trials`` more trials of the calibration study; returns the study.

    Each trial sets the searched constants of ``physics`` and is scored over the starts of
    ``settings``; with an ``executor`` the starts are measured at once (same values). A
    study in ``storage`` (an optuna storage or its URL; ``None`` keeps it in memory) under
    ``study_name`` is continued, not restarted. On a fresh study the first trial is
    ``physics``' own constants, when they lie in :data:`SEARCH_SPACE`, as a reference.

    The TPE sampler is seeded with the settings' seed plus the number of trials already in
    the study: the same sequence of calls gives the same trials, and a resumed study does
    not replay the random start-up points of its first call.

    Args:
        callbacks: optuna's, called after each trial.
        holds_lock: this process holds the study (``selfex calibrate`` holds
            :func:`~selfex_marl.cli.storage.study_lock`): a running trial is then a
            killed process's, and is marked failed.

    Raises:
        ValueError: ``trials`` is negative, the stored study is not a calibration (not one
            objective to minimise, or settings that are not a mapping), or it was run with
            other settings (intervals, seed, conditions or fixed physics fields), whose
            scores would not be comparable.
        VersionMismatch: the stored study was made with other MuJoCo or numpy versions
            (unless ``allow_version_mix``).
    """
    if trials < 0:
        raise ValueError(f"trials must be >= 0, got {trials}")
    recorded = settings.stored(physics)
    study = optuna.create_study(
        storage=storage, study_name=study_name, direction="minimize", load_if_exists=True,
    )
    where = storage if isinstance(storage, str) else getattr(storage, "url", "the storage")
    if study.directions != [optuna.study.StudyDirection.MINIMIZE]:
        raise ValueError(f"study {study_name!r} in {where} is not a calibration (its objectives are "
                         f"{[d.name.lower() for d in study.directions]}); use another --study-name or storage")
    stored = study.user_attrs.get("settings")
    if stored is not None and not isinstance(stored, dict):
        raise ValueError(f"study {study_name!r} in {where} is not a calibration (its settings are a "
                         f"{type(stored).__name__}); use another --study-name or storage")
    if stored is None:
        study.set_user_attr("settings", recorded)
    elif changed := settings_changes(stored, recorded):
        raise ValueError(
            f"study {study_name!r} in {where} was run with other {', '.join(changed)} "
            f"({ {k: stored.get(k) for k in changed} }); use another --study-name or storage"
        )
    check_study_versions(study, f"study {study_name!r} in {where}", allow_version_mix)
    if holds_lock:
        for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
            study.tell(trial.number, state=optuna.trial.TrialState.FAIL)
    if not study.trials:
        space = search_space(physics)
        reference = {r.name: getattr(physics, r.name) for r in space}
        if all(r.contains(reference[r.name]) for r in space):
            study.enqueue_trial(reference, user_attrs={"reference": "base config"})
    study.sampler = optuna.samplers.TPESampler(seed=settings.seed + len(study.trials))
    if trials:
        study.optimize(make_objective(physics, settings, executor), n_trials=trials, callbacks=list(callbacks))
    return study


def calibrate(
    trials: int, storage: str | optuna.storages.BaseStorage, physics: CreatureConfig, settings: Settings,
    executor: Executor | None = None, *, study_name: str = DEFAULT_STUDY_NAME, callbacks: Sequence = (),
    holds_lock: bool = False, allow_version_mix: bool = False,
) -> dict[str, Any]:
    """:func:`run_study`, then the best trial's report
    (:func:`~selfex_marl.experiments.calibration.report.best_report`).

    Raises:
        NoFiniteTrial: the study has no completed trial without a physics blow-up.
        ValueError, VersionMismatch: see :func:`run_study`.
    """
    study = run_study(trials, storage, physics, settings, executor, study_name=study_name, callbacks=callbacks,
                      holds_lock=holds_lock, allow_version_mix=allow_version_mix)
    return best_report(study)


def evaluate(
    physics: CreatureConfig, settings: Settings, executor: Executor | None = None, *,
    sensitivity: float | None = None, vary: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Scores ``physics`` itself over the starts of ``settings``; optionally each searched constant ±``sensitivity``.

    Returns:
        ``{"params" (the searched constants and ``scale_friction``), "settings", **summarise(...)}``,
        plus ``"sensitivity": {field: {"-": summary, "+": summary}}`` (each constant times
        ``1 ∓ sensitivity``, the others unchanged).

    ``vary`` limits the sensitivity to those searched constants (default: all of them), so
    that the table can be computed in parallel processes.

    Raises:
        CalibrationPhysicsError: the physics blew up.
        ValueError: ``sensitivity`` is not in (0, 1), or ``vary`` names a constant that is
            not searched.
    """
    if sensitivity is not None and not 0 < sensitivity < 1:
        raise ValueError(f"sensitivity must be in (0, 1), got {sensitivity}")
    space = search_space(physics)
    searched = [r.name for r in space if not r.choices]  # a categorical field has no ± step
    unknown = sorted(set(vary or ()) - set(searched))
    if unknown:
        raise ValueError(f"cannot vary {unknown}: the searched constants are {searched}")
    starts = settings.starts(physics.n_units)

    def scored(constants: CreatureConfig) -> dict[str, Any]:
        return summarise(measure_over(constants, settings.intervals, starts, settings.seed, executor))

    params = {r.name: getattr(physics, r.name) for r in space}
    shown = {**params, "scale_friction": physics.scale_friction}  # not searched, but what it does is reported
    report: dict[str, Any] = {"params": shown, "settings": settings.stored(physics), **scored(physics)}
    if sensitivity is not None:
        report["sensitivity_step"] = sensitivity
        report["sensitivity"] = {
            name: {
                sign: scored(replace(physics, **{name: value * factor}))
                for sign, factor in (("-", 1 - sensitivity), ("+", 1 + sensitivity))
            }
            for name, value in params.items() if name in searched and (not vary or name in vary)
        }
    return report
