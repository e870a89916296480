"""``selfex calibrate --space family``: the whole physics family searched against Table 2.

The five constants of ``constants.SEARCH_SPACE`` are one joint model's knobs; the
ranking of the patterns stays the paper's turned round whatever they are. This study
searches the family: the joint model (ball, twist, universal about either second axis),
its bend limit and spring, the contacts' softness (``solref``/``solimp``, floor and cubes
apart), contact dimensionality, the friction cone, noslip, scale-like friction, the time
step and the integrator, together with the five constants (:data:`FAMILY_SPACE`).

**Scores.** A candidate is judged on two things, both stored with every trial: the
largest relative error of a pattern's mean avgΔS against Table 2, and Kendall τ-b of the
five means against Table 2's. The sampler minimises one number made of both
(:func:`family_score`): the largest ``|ln(mean / target)|`` over the patterns plus
:data:`TAU_WEIGHT` ``· (1 − τ)``, so that at equal fit the paper's order wins. The goal
region (every pattern within ±20 %, τ ≥ 0.6) is a score of at most about 0.32.

**Multi-fidelity.** A trial is scored on the rungs of :data:`DEFAULT_RUNGS` in turn:
a few intervals from the plain start first, then more starts and intervals, then
Table 2's 50 intervals over five starts. After each rung but the last, optuna's
``PercentilePruner`` stops the trial unless its score is among the best quarter of the
trials that reached that rung; only the last rung's score is a trial's value. Each rung
runs its (start, pattern) episodes on the shared executor at once (``measure_over``).

Why optuna again: its TPE sampler takes categorical, conditional and continuous
dimensions together (a bend limit only where it is on, ``impratio`` only with elliptic
cones), its pruners are multi-fidelity as it is, and its storage makes the search
resumable (the calibration's reasons, ``constants.py``).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import optuna

from selfex_marl.config import CreatureConfig, settings_changes
from selfex_marl.envs.starts import StartCondition
from selfex_marl.experiments.calibration.constants import (
    PAPER_TARGETS,
    PHYSICS_ERROR_PENALTY,
    CalibrationPhysicsError,
    measure_over,
    start_conditions,
    summarise,
)
from selfex_marl.provenance import check_study_versions
from selfex_marl.runtime.executor import Executor

TAU_WEIGHT = 0.25
"""Weight of ``1 − τ`` in :func:`family_score`: τ = 1 against τ = −1 is worth half a log unit
(a factor 1.65 on the worst pattern)."""
GOAL_RELATIVE_ERROR = 0.20
"""The goal: every pattern's mean within this of Table 2 ..."""
GOAL_TAU = 0.6
"""... and Kendall τ-b at least this."""
DEFAULT_STUDY_NAME = "family"

JOINT_MODELS: dict[str, dict[str, str]] = {
    "ball": {"joint": "ball"},
    "twist": {"joint": "twist"},
    "universal_Z": {"joint": "universal", "universal_axis": "Z"},
    "universal_Y": {"joint": "universal", "universal_axis": "Y"},
}
"""The search's joint models, as the physics fields each sets."""


@dataclass(frozen=True)
class Rung:
    """One fidelity of the score: so many starts, so many intervals."""

    conditions: int
    intervals: int

    def __post_init__(self) -> None:
        for name in ("conditions", "intervals"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"a rung's {name} must be an int >= 1, got {value!r}")

    def __str__(self) -> str:
        return f"{self.conditions}x{self.intervals}"


DEFAULT_RUNGS = (Rung(1, 8), Rung(3, 25), Rung(5, 50))
"""The plain start for 8 intervals; 3 starts for 25; 5 starts for Table 2's 50."""


def parse_rungs(text: str) -> tuple[Rung, ...]:
    """Parses ``"1x8,3x25,5x50"`` (starts x intervals per rung, rising).

    Raises:
        ValueError: not that form, or a rung with fewer starts or intervals than the one before.
    """
    rungs = []
    for part in text.split(","):
        starts, sep, intervals = part.strip().partition("x")
        try:
            rungs.append(Rung(int(starts), int(intervals)))
        except ValueError:
            raise ValueError(f"rungs must look like 1x8,3x25,5x50 (starts x intervals), got {text!r}") from None
    for before, after in zip(rungs, rungs[1:]):
        if after.conditions < before.conditions or after.intervals < before.intervals:
            raise ValueError(f"each rung needs at least the starts and intervals of the one before, got {text!r}")
    return tuple(rungs)


@dataclass(frozen=True)
class FamilySettings:
    """How the family search scores a candidate: ``selfex calibrate --space family``'s options
    (each field's docstring, first paragraph, is its ``--help``).

    Raises:
        ValueError: naming the first setting out of range.
    """

    rungs: tuple[Rung, ...] = DEFAULT_RUNGS
    """The fidelities, starts x intervals, lowest first; a trial goes on to the next only if among
    the best quarter.

    The last one's score is a trial's value; "the best quarter" is :attr:`keep_percentile`'s default."""
    seed: int = 0
    """Seeds the sampler, the jittered starts and the environment."""
    keep_percentile: float = 25.0
    """After each rung but the last, a trial goes on only if its score is in this best
    percentage of the trials that reached the rung."""
    startup_trials: int = 30
    """Trials scored on every rung before any is pruned (and before TPE takes over from
    random sampling)."""
    joints: tuple[str, ...] = tuple(JOINT_MODELS)
    """The joint models searched (names of :data:`JOINT_MODELS`): all of them, or a search
    inside one or some."""

    def __post_init__(self) -> None:
        if not self.rungs:
            raise ValueError("rungs must hold at least one rung")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        if not 0 < self.keep_percentile <= 100:
            raise ValueError(f"keep_percentile must be in (0, 100], got {self.keep_percentile!r}")
        if not isinstance(self.startup_trials, int) or self.startup_trials < 0:
            raise ValueError(f"startup_trials must be an int >= 0, got {self.startup_trials!r}")
        unknown = [j for j in self.joints if j not in JOINT_MODELS]
        if not self.joints or unknown or len(set(self.joints)) != len(self.joints):
            raise ValueError(f"joints must be distinct names of {list(JOINT_MODELS)}, got {list(self.joints)}")

    def starts(self, n_units: int) -> tuple[StartCondition, ...]:
        """Every rung's starts: the plain one, then drawn from the seed (a rung takes the first ones)."""
        return start_conditions(max(r.conditions for r in self.rungs), self.seed, n_units)

    def stored(self, physics: CreatureConfig) -> dict[str, Any]:
        """What, besides a trial's parameters, its scores depend on: a resumed study must match."""
        fixed = {k: v for k, v in asdict(physics).items() if k not in _SET_BY_THE_SEARCH}
        stored = {"space": "family", "rungs": [str(r) for r in self.rungs], "seed": self.seed,
                  "keep_percentile": self.keep_percentile, "startup_trials": self.startup_trials,
                  "config": json.loads(json.dumps(fixed))}
        return stored if self.joints == tuple(JOINT_MODELS) else {**stored, "joints": list(self.joints)}


def _log(trial: optuna.Trial, name: str, low: float, high: float) -> float:
    return trial.suggest_float(name, low, high, log=True)


def _solimp(hardness: float) -> tuple[float, float, float, float, float]:
    """A ``solimp`` from one number: ``dmin = hardness``, ``dmax`` 0.05 above it (MuJoCo's
    default is hardness 0.9), MuJoCo's default width, midpoint and power."""
    return (hardness, min(round(hardness + 0.05, 9), 0.999), 0.001, 0.5, 2.0)


def suggest_physics(trial: optuna.Trial, base: CreatureConfig,
                    joints: Sequence[str] = tuple(JOINT_MODELS)) -> CreatureConfig:
    """The candidate physics of ``trial``: :data:`FAMILY_SPACE` on top of ``base``, the joint
    model one of ``joints``.

    Conditional dimensions are asked only where they act: the bend limit where it is on
    (never for the twist joint, which does not bend), ``impratio`` with elliptic cones, the
    stiffness where there is a spring, ``scale_friction`` where it is on. Contact time
    constants are asked in time steps (2 to 20), so that no candidate is one MuJoCo would
    silently stiffen.
    """
    joint = trial.suggest_categorical("joint_model", list(joints))
    timestep = trial.suggest_categorical("timestep", [0.005, 0.01, 0.02])
    fields: dict[str, Any] = {
        **JOINT_MODELS[joint],
        "timestep": timestep,
        "integrator": trial.suggest_categorical("integrator", ["implicitfast", "Euler"]),
        "force_scale": trial.suggest_float("force_scale", 8.0, 30.0),
        "friction": trial.suggest_float("friction", 0.2, 1.5),
        "floor_friction": trial.suggest_float("floor_friction", 0.3, 2.0),
        "joint_damping": _log(trial, "joint_damping", 0.01, 5.0),
        "viscosity": _log(trial, "viscosity", 0.05, 3.0),
        "condim": trial.suggest_categorical("condim", [3, 4, 6]),
        "cone": trial.suggest_categorical("cone", ["pyramidal", "elliptic"]),
        "noslip_iterations": trial.suggest_categorical("noslip_iterations", [0, 4]),
    }
    for side in ("floor", "cube"):
        steps = _log(trial, f"{side}_solref_steps", 2.0, 20.0)
        fields[f"{side}_solref"] = (steps * timestep, trial.suggest_float(f"{side}_damping_ratio", 0.2, 2.0))
        fields[f"{side}_solimp"] = _solimp(trial.suggest_float(f"{side}_hardness", 0.8, 0.99))
    fields["joint_stiffness"] = _log(trial, "joint_stiffness", 0.1, 30.0) if trial.suggest_categorical(
        "spring", [False, True]) else 0.0
    bendable = joint != "twist"
    fields["bend_limit"] = trial.suggest_float("bend_limit", 5.0, 22.0) if bendable and trial.suggest_categorical(
        "bend_limited", [False, True]) else None
    fields["impratio"] = _log(trial, "impratio", 1.0, 10.0) if fields["cone"] == "elliptic" else 1.0
    fields["scale_friction"] = trial.suggest_float("scale_friction", 0.1, 1.0) if trial.suggest_categorical(
        "scales", [False, True]) else 0.0
    return replace(base, **fields)


FAMILY_SPACE = (
    "joint_model", "timestep", "integrator", "force_scale", "friction", "floor_friction", "joint_damping",
    "viscosity", "condim", "cone", "noslip_iterations", "floor_solref_steps", "floor_damping_ratio",
    "floor_hardness", "cube_solref_steps", "cube_damping_ratio", "cube_hardness", "spring", "joint_stiffness",
    "bend_limited", "bend_limit", "impratio", "scales", "scale_friction",
)
"""The search's dimensions, as :func:`suggest_physics` names them."""

_SET_BY_THE_SEARCH = frozenset({
    "joint", "universal_axis", "timestep", "integrator", "force_scale", "friction", "floor_friction",
    "joint_damping", "viscosity", "condim", "cone", "noslip_iterations", "floor_solref", "floor_solimp",
    "cube_solref", "cube_solimp", "joint_stiffness", "bend_limit", "impratio", "scale_friction",
    "max_intervals", "reward",
})
"""Physics fields a trial sets (and two that do not change avgΔS); the others come from the base."""


def reference_params(physics: CreatureConfig) -> dict[str, Any] | None:
    """``physics`` as the search's parameters (to enqueue it as a reference trial), or None
    where the family cannot express it (a value outside its ranges or choices)."""
    joint = next((k for k, v in JOINT_MODELS.items()
                  if v == {"joint": physics.joint, **({"universal_axis": physics.universal_axis}
                                                      if physics.joint == "universal" else {})}), None)
    params: dict[str, Any] = {
        "joint_model": joint, "timestep": physics.timestep, "integrator": physics.integrator,
        "force_scale": physics.force_scale, "friction": physics.friction, "floor_friction": physics.floor_friction,
        "joint_damping": physics.joint_damping, "viscosity": physics.viscosity, "condim": physics.condim,
        "cone": physics.cone, "noslip_iterations": physics.noslip_iterations,
        "spring": physics.joint_stiffness > 0, "bend_limited": physics.bend_limit is not None,
        "scales": physics.scale_friction > 0,
    }
    for side in ("floor", "cube"):
        (time_constant, ratio), solimp = getattr(physics, f"{side}_solref"), getattr(physics, f"{side}_solimp")
        if solimp != _solimp(solimp[0]):
            return None
        params.update({f"{side}_solref_steps": time_constant / physics.timestep, f"{side}_damping_ratio": ratio,
                       f"{side}_hardness": solimp[0]})
    optional = {"joint_stiffness": (physics.joint_stiffness, params["spring"]),
                "bend_limit": (physics.bend_limit, params["bend_limited"]),
                "impratio": (physics.impratio, physics.cone == "elliptic"),
                "scale_friction": (physics.scale_friction, params["scales"])}
    params.update({name: value for name, (value, used) in optional.items() if used})
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        probe = optuna.create_study()
        probe.enqueue_trial(params)
        trial = probe.ask()
        same = suggest_physics(trial, physics) == physics
        inside = all(_within(trial.distributions[name], value) for name, value in trial.params.items())
    except (ValueError, TypeError, KeyError):
        return None
    finally:
        optuna.logging.set_verbosity(verbosity)
    return params if joint is not None and same and inside else None


def _within(distribution: optuna.distributions.BaseDistribution, value: Any) -> bool:
    """Whether ``value`` is one the search could sample (optuna takes a fixed value outside, with a warning)."""
    if isinstance(distribution, optuna.distributions.CategoricalDistribution):
        return value in distribution.choices
    return distribution.low <= value <= distribution.high


def family_score(summary: Mapping[str, Any]) -> float:
    """The largest ``|ln(mean / target)|`` of a pattern plus :data:`TAU_WEIGHT` ``· (1 − τ)``
    (τ undefined, every pattern alike, counts as 0)."""
    worst = max(row["log_error"] for row in summary["patterns"].values())
    tau = summary["kendall_tau"]
    return worst + TAU_WEIGHT * (1 - (0.0 if tau is None else tau))


def meets_goal(summary: Mapping[str, Any]) -> bool:
    """Whether every pattern's mean is within :data:`GOAL_RELATIVE_ERROR` and τ ≥ :data:`GOAL_TAU`."""
    tau = summary["kendall_tau"]
    return summary["max_relative_error"] <= GOAL_RELATIVE_ERROR and tau is not None and tau >= GOAL_TAU


def make_objective(physics: CreatureConfig, settings: FamilySettings, executor: Executor | None = None,
                   ) -> Callable[[optuna.Trial], float]:
    """The optuna objective: a candidate scored rung by rung, pruned between rungs.

    Each trial stores, per rung reached, its summary (``rung0``, ``rung1`` ...: per-pattern
    means, the largest relative error, τ), its physics fields (``physics``) and its wall
    time (``seconds``); a blow-up stores ``physics_error`` and scores
    :data:`~selfex_marl.experiments.calibration.constants.PHYSICS_ERROR_PENALTY`.
    """
    starts = settings.starts(physics.n_units)

    def objective(trial: optuna.Trial) -> float:
        began = time.perf_counter()
        candidate = suggest_physics(trial, physics, settings.joints)
        trial.set_user_attr("physics", json.loads(json.dumps(
            {k: v for k, v in asdict(candidate).items() if k in _SET_BY_THE_SEARCH - {"max_intervals", "reward"}})))
        score = PHYSICS_ERROR_PENALTY
        for step, rung in enumerate(settings.rungs):
            try:
                per_start = measure_over(candidate, rung.intervals, starts[:rung.conditions], settings.seed, executor)
            except CalibrationPhysicsError as exc:
                trial.set_user_attr("physics_error", str(exc))
                return PHYSICS_ERROR_PENALTY
            summary = summarise(per_start, PAPER_TARGETS)
            score = family_score(summary)
            trial.set_user_attr(f"rung{step}", summary)
            trial.set_user_attr("seconds", time.perf_counter() - began)
            if step < len(settings.rungs) - 1:
                trial.report(score, step)
                if trial.should_prune():
                    raise optuna.TrialPruned()
        return score

    return objective


def open_study(storage: str | optuna.storages.BaseStorage | None, physics: CreatureConfig,
               settings: FamilySettings, study_name: str = DEFAULT_STUDY_NAME,
               allow_version_mix: bool = False) -> optuna.Study:
    """Creates or loads the family study, checking that it is one with these settings.

    Raises:
        ValueError: the stored study is not a family study, or has other settings.
        VersionMismatch: made with other MuJoCo or numpy versions (unless ``allow_version_mix``).
    """
    study = optuna.create_study(storage=storage, study_name=study_name, direction="minimize", load_if_exists=True)
    where = storage if isinstance(storage, str) else getattr(storage, "url", "the storage")
    recorded, stored = settings.stored(physics), study.user_attrs.get("settings")
    if study.directions != [optuna.study.StudyDirection.MINIMIZE] or (
            stored is not None and (not isinstance(stored, dict) or stored.get("space") != "family")):
        raise ValueError(f"study {study_name!r} in {where} is not a family search; use another --study-name "
                         "or storage")
    if stored is None:
        study.set_user_attr("settings", recorded)
    elif changed := settings_changes(stored, recorded):
        raise ValueError(f"study {study_name!r} in {where} was run with other {', '.join(changed)} "
                         f"({ {k: stored.get(k) for k in changed} }); use another --study-name or storage")
    check_study_versions(study, f"study {study_name!r} in {where}", allow_version_mix)
    return study


def run_family_study(
    trials: int, storage: str | optuna.storages.BaseStorage | None, physics: CreatureConfig,
    settings: FamilySettings, executor: Executor | None = None, *, study_name: str = DEFAULT_STUDY_NAME,
    callbacks: Sequence = (), holds_lock: bool = False, allow_version_mix: bool = False,
) -> optuna.Study:
    """Runs ``trials`` more trials of the family search; returns the study (resumed if stored).

    The sampler (TPE, multivariate, grouped by the conditional branches) and the pruner
    are seeded from the settings' seed plus the trials already stored, as the
    calibration's, so a resumed search does not replay its start.

    Args:
        holds_lock: this process holds the study, so a trial still marked running is a
            killed process's and is marked failed.

    Raises:
        ValueError: ``trials`` is negative; see :func:`open_study`.
    """
    if trials < 0:
        raise ValueError(f"trials must be >= 0, got {trials}")
    study = open_study(storage, physics, settings, study_name, allow_version_mix)
    if holds_lock:
        for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
            study.tell(trial.number, state=optuna.trial.TrialState.FAIL)
    failed = optuna.trial.TrialState.FAIL
    measured = {t.user_attrs.get("reference") for t in study.get_trials(deepcopy=False) if t.state != failed}
    for model in settings.joints:  # the base physics with each joint model, as references
        fields = JOINT_MODELS[model]
        label = f"base config, {model} joint"
        reference = reference_params(replace(physics, **fields))
        if reference is not None and label not in measured:  # again where a killed process lost it
            study.enqueue_trial(reference, user_attrs={"reference": label})
    done = len(study.trials)
    # multivariate with groups: TPE models the dimensions that are asked together jointly
    # (a joint model's bend limit with its time step ...), each conditional branch on its own
    with warnings.catch_warnings():  # optuna marks both options experimental
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.sampler = optuna.samplers.TPESampler(seed=settings.seed + done, multivariate=True, group=True,
                                                   n_startup_trials=max(settings.startup_trials - done, 0))
    study.pruner = optuna.pruners.PercentilePruner(settings.keep_percentile, n_startup_trials=settings.startup_trials,
                                                   n_warmup_steps=0)
    if trials:
        study.optimize(make_objective(physics, settings, executor), n_trials=trials, callbacks=list(callbacks))
    return study


def trial_summary(trial: optuna.trial.FrozenTrial) -> tuple[int, dict[str, Any]] | None:
    """The highest rung a trial reached and its summary there; None for a blow-up or no rung."""
    rungs = sorted(int(k[4:]) for k in trial.user_attrs if k.startswith("rung") and k[4:].isdigit())
    if not rungs or "physics_error" in trial.user_attrs:
        return None
    return rungs[-1], trial.user_attrs[f"rung{rungs[-1]}"]


def family_report(study: optuna.Study) -> dict[str, Any]:
    """The search as plain data: counts, the best candidate overall and per joint model (on
    the last rung), and the convergence (the best last-rung score after each trial).

    Returns:
        ``{"study_name", "settings", "trials", "complete", "pruned", "physics_errors",
        "seconds", "best", "best_per_joint": {model: best}, "convergence": [[trial, best]],
        "scored": [[trial, joint model, score, largest relative error, τ]]}`` (the last
        for every trial scored on the last rung),
        each best ``{"trial", "score", "meets_goal", "params", "physics", **summary}``;
        a joint model no trial completed is absent.
    """
    settings = study.user_attrs.get("settings", {})
    last = len(settings.get("rungs", [None])) - 1
    finished = [t for t in study.trials if t.state.is_finished()]
    complete = [t for t in finished if t.state == optuna.trial.TrialState.COMPLETE and f"rung{last}" in t.user_attrs
                and "physics_error" not in t.user_attrs]

    def entry(trial: optuna.trial.FrozenTrial) -> dict[str, Any]:
        summary = trial.user_attrs[f"rung{last}"]
        return {"trial": trial.number, "score": trial.value, "meets_goal": meets_goal(summary),
                "params": dict(trial.params), "physics": trial.user_attrs.get("physics", {}), **summary}

    best_per_joint = {}
    for model in JOINT_MODELS:
        of_model = [t for t in complete if t.params.get("joint_model") == model]
        if of_model:
            best_per_joint[model] = entry(min(of_model, key=lambda t: (t.value, t.number)))
    convergence, best = [], math.inf
    for trial in sorted(finished, key=lambda t: t.number):
        if trial in complete:
            best = min(best, trial.value)
        if math.isfinite(best):
            convergence.append([trial.number, best])
    return {
        "study_name": study.study_name, "settings": settings, "trials": len(finished),
        "complete": len(complete), "pruned": sum(t.state == optuna.trial.TrialState.PRUNED for t in finished),
        "physics_errors": sum("physics_error" in t.user_attrs for t in finished),
        "seconds": sum(t.user_attrs.get("seconds", 0.0) for t in finished),
        "best": entry(min(complete, key=lambda t: (t.value, t.number))) if complete else None,
        "best_per_joint": best_per_joint, "convergence": convergence,
        "scored": [[t.number, t.params.get("joint_model"), t.value,
                    t.user_attrs[f"rung{last}"]["max_relative_error"], t.user_attrs[f"rung{last}"]["kendall_tau"]]
                   for t in complete],
    }
