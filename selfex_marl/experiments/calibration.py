"""``selfex calibrate``: search the physics constants against Table 2's pattern rows.

The paper ran its creature in jinngine and gives none of its physics constants, so this
project searches for MuJoCo constants under which the five pre-coded patterns of Table 1
move the creature by about Table 2's amounts (avgΔS 0.26, 0.21, 0.21, 0.33, 0.25 cube
edges per interval). This module is the command that runs, and reproduces, the search.

Why optuna: it is a well-kept, widely used library for exactly this kind of black-box
search over a few continuous constants; its TPE sampler spends the budget where the fit
is good instead of on a fixed grid, which matters on the rough, stick-slip landscape here
(the measures jump when a force crosses a friction or tipping threshold, see
``docs/calibration.md``); a seeded sampler makes the search reproducible; and its own
storage (``sqlite:///calibration.db``) keeps every trial on disk, so an interrupted or
too-short search resumes where it stopped by rerunning the same command
(``load_if_exists``) instead of starting over.

What is searched (:data:`SEARCH_SPACE`) and what is not:

* ``force_scale``, ``friction``, ``joint_damping`` and ``viscosity`` are searched.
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

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from typing import Any

import optuna

from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.baselines import run_pattern
from selfex_marl.experiments.paper import TABLE_2
from selfex_marl.patterns import PATTERN_NAMES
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
    """The config field."""
    low: float
    """Lower bound (inclusive)."""
    high: float
    """Upper bound (inclusive)."""
    log: bool = False
    """Sample on a log scale (for constants whose effect goes with their order of magnitude)."""
    why: str = ""
    """Why this range."""

    def suggest(self, trial: optuna.Trial) -> float:
        """Returns optuna's suggestion for this field in ``trial``."""
        return trial.suggest_float(self.name, self.low, self.high, log=self.log)

    def contains(self, value: float) -> bool:
        """Whether ``value`` lies in the range."""
        return self.low <= value <= self.high


SEARCH_SPACE: tuple[SearchRange, ...] = (
    SearchRange(
        "force_scale", 6.0, 16.0,
        why="newtons per unit of force; the cube weighs m g = 9.81 N. Below ~6 N no pattern "
            "moves at all (every force is under the sliding threshold μ m g); above ~16 N the "
            "+Y forces throw the cubes up and the chain tumbles (avgΔS > 1)",
    ),
    SearchRange(
        "friction", 0.5, 1.6,
        why="sliding friction of every geom; below 0.5 the chain skates (Type5 > 1 edge per "
            "interval at any force that moves Type1), above ~1.5 nothing slides",
    ),
    SearchRange(
        "joint_damping", 0.1, 10.0, log=True,
        why="ball-joint damping (N·m·s/rad); it damps twisting and bending between "
            "neighbours, from barely to strongly",
    ),
    SearchRange(
        "viscosity", 0.05, 3.0, log=True,
        why="drag of the medium (MuJoCo option.viscosity); it smooths the stick-slip and "
            "tipping jumps, and was the one extra knob that clearly improved the fit",
    ),
)
"""The constants searched, with their ranges. ``cube_mass`` and ``timestep`` are fixed
(see the module docstring)."""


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


def measure_patterns(config: CreatureConfig, intervals: int, seed: int = 0,
                     executor: Executor | None = None) -> dict[str, float]:
    """Plays every pre-coded pattern for ``intervals`` intervals; returns its avgΔS.

    Args:
        executor: plays the five patterns at once; None plays them here, one after another.

    Raises:
        CalibrationPhysicsError: the physics blew up in some pattern (the message names it).
    """
    config = replace(config, max_intervals=intervals)
    if executor is None:
        runs = {name: run_pattern(name, config, seed) for name in PATTERN_NAMES}
    else:
        futures = {name: executor.submit(run_pattern, name, config, seed) for name in PATTERN_NAMES}
        runs = {name: future.result() for name, future in futures.items()}
    measured = {}
    for name in PATTERN_NAMES:
        metrics = runs[name]
        if metrics.physics_error:
            raise CalibrationPhysicsError(f"{name}: {metrics.physics_error} after {metrics.intervals} intervals")
        measured[name] = metrics.summary()["avg_delta_s"]
    return measured


def config_for(params: Mapping[str, float], base: CreatureConfig) -> CreatureConfig:
    """Returns ``base`` with the searched fields set to ``params``."""
    return replace(base, **dict(params))


def make_objective(base: CreatureConfig, intervals: int, seed: int = 0, executor: Executor | None = None):
    """Returns the optuna objective: :func:`calibration_error` of a trial's constants.

    Each trial stores its measured avgΔS (``measured``) and relative errors as user
    attributes, so the report needs no rerun. A physics blow-up stores ``physics_error``
    and scores :data:`PHYSICS_ERROR_PENALTY`.
    """

    def objective(trial: optuna.Trial) -> float:
        params = {r.name: r.suggest(trial) for r in SEARCH_SPACE}
        try:
            config = config_for(params, base)
            measured = (measure_patterns(config, intervals, seed) if executor is None
                        else measure_patterns(config, intervals, seed, executor=executor))
        except CalibrationPhysicsError as exc:
            trial.set_user_attr("physics_error", str(exc))
            return PHYSICS_ERROR_PENALTY
        trial.set_user_attr("measured", measured)
        trial.set_user_attr("relative_errors", relative_errors(measured, PAPER_TARGETS))
        return calibration_error(measured, PAPER_TARGETS)

    return objective


def _fixed_settings(base: CreatureConfig, intervals: int, seed: int) -> dict[str, Any]:
    """What, besides the searched constants, determines a trial's score."""
    searched = {r.name for r in SEARCH_SPACE}
    fixed = {k: v for k, v in asdict(base).items() if k not in searched and k != "max_intervals"}
    return {"intervals": intervals, "seed": seed, "config": fixed}


def run_study(
    trials: int,
    storage: str | optuna.storages.BaseStorage | None = DEFAULT_STORAGE,
    study_name: str = DEFAULT_STUDY_NAME,
    intervals: int = 50,
    seed: int = 0,
    base: CreatureConfig | None = None,
    callbacks: list | None = None,
    executor: Executor | None = None,
) -> optuna.Study:
    """Runs ``trials`` more trials of the calibration study; returns the study.

    With an ``executor`` a trial's five patterns run at once (same results).

    A study in ``storage`` (an optuna storage or its URL; ``None`` keeps it in memory) under
    ``study_name`` is continued, not restarted. On a fresh study the first trial is the
    base config's own constants, when they lie in :data:`SEARCH_SPACE`, as a reference.

    The TPE sampler is seeded with ``seed`` plus the number of trials already in the
    study: the same sequence of calls gives the same trials, and a resumed study does not
    replay the random start-up points of its first call.

    Raises:
        ValueError: ``trials`` or ``intervals`` is out of range, or the stored study was
            run with other settings (intervals, seed or fixed config fields), whose scores
            would not be comparable.
    """
    if trials < 0:
        raise ValueError(f"trials must be >= 0, got {trials}")
    if intervals < 1:
        raise ValueError(f"intervals must be >= 1, got {intervals}")
    base = base if base is not None else CreatureConfig()
    settings = _fixed_settings(base, intervals, seed)
    study = optuna.create_study(
        storage=storage, study_name=study_name, direction="minimize", load_if_exists=True,
    )
    stored = study.user_attrs.get("settings")
    if stored is None:
        study.set_user_attr("settings", settings)
    elif stored != settings:
        changed = sorted(k for k in settings if stored.get(k) != settings[k])
        raise ValueError(
            f"study {study_name!r} was run with other {', '.join(changed)} "
            f"({ {k: stored.get(k) for k in changed} }); use another --study-name or storage"
        )
    if not study.trials:
        reference = {r.name: float(getattr(base, r.name)) for r in SEARCH_SPACE}
        if all(r.contains(reference[r.name]) for r in SEARCH_SPACE):
            study.enqueue_trial(reference, user_attrs={"reference": "base config"})
    study.sampler = optuna.samplers.TPESampler(seed=seed + len(study.trials))
    if trials:
        study.optimize(make_objective(base, intervals, seed, executor), n_trials=trials, callbacks=callbacks)
    return study


def best_report(study: optuna.Study) -> dict[str, Any]:
    """Returns the best finite trial's constants, measures and errors, as plain data.

    Raises:
        ValueError: the study has no completed trial without a physics blow-up.
    """
    good = [
        t for t in study.trials
        if t.state == optuna.trial.TrialState.COMPLETE and "measured" in t.user_attrs
    ]
    if not good:
        raise ValueError(f"study {study.study_name!r} has no completed trial without a physics error")
    best = min(good, key=lambda t: (t.value, t.number))
    blown = sum(1 for t in study.trials if "physics_error" in t.user_attrs)
    return {
        "study_name": study.study_name,
        "trials": len(study.trials),
        "physics_errors": blown,
        "settings": study.user_attrs.get("settings"),
        "best_trial": best.number,
        "error": best.value,
        "params": dict(best.params),
        "measured": dict(best.user_attrs["measured"]),
        "targets": dict(PAPER_TARGETS),
        "relative_errors": dict(best.user_attrs["relative_errors"]),
    }


def physics_flags(params: Mapping[str, float]) -> str:
    """Returns the ``--physics FIELD=VALUE`` flags that set ``params``."""
    return " ".join(f"--physics {name}={value!r}" for name, value in params.items())


def reproduce_command(report: Mapping[str, Any]) -> str:
    """The ``selfex baselines`` command line that measures the best trial again.

    It sets the searched constants, every fixed config field the study ran with that
    differs from the defaults, and the study's intervals and seed: all a score depends on.
    """
    settings = report.get("settings") or {}
    defaults = asdict(CreatureConfig())
    fixed = {k: v for k, v in settings.get("config", {}).items() if defaults.get(k) != v}
    flags = physics_flags({**fixed, **report["params"]})
    tail = " ".join(f"--{name} {settings[name]}" for name in ("intervals", "seed") if name in settings)
    return " ".join(part for part in ("selfex", flags, "baselines", tail) if part)


def format_report(report: Mapping[str, Any]) -> str:
    """Formats :func:`best_report` for the terminal."""
    lines = [
        f"study {report['study_name']!r}: {report['trials']} trials "
        f"({report['physics_errors']} physics errors); best is trial {report['best_trial']}, "
        f"error {report['error']:.5f} (mean squared log ratio)",
        "",
        "best constants:",
    ]
    lines += [f"  {name} = {value!r}" for name, value in report["params"].items()]
    lines += [
        "",
        "| MP | avgΔS | paper | rel. error |",
        "|---|---:|---:|---:|",
    ]
    for name, target in report["targets"].items():
        lines.append(
            f"| {name} | {report['measured'][name]:.3f} | {target:.2f} "
            f"| {report['relative_errors'][name]:+.1%} |"
        )
    lines += ["", "reproduce with:", f"  {reproduce_command(report)}"]
    return "\n".join(lines)
