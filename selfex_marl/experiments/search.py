"""The search (``selfex search``): does any setting of SelfEx's constants and readings reach the headline?

A multi-objective optuna study (TPE) over SelfEx's constants and the switches of its
open readings (:data:`SPACE`): minimise the mean EnC_tot, maximise the mean avgΔS over
the training seeds (``--seeds``), every run ``--intervals`` intervals. Then every
Pareto-optimal trial, and the default configuration, run on the held-out seeds
(``--holdout-seeds``), and the patterns once (they are deterministic): ``DIR/pareto.csv``,
``DIR/front.png`` and ``DIR/best.json`` (:mod:`~selfex_marl.experiments.search_report`).

Resumable and Ctrl-C safe: the study lives in ``--storage`` (default
``sqlite:///DIR/study.db``) and every run in ``DIR/runs/`` (a run file whose key still
matches is never run again). ``--trials N`` is the number of completed trials wanted:
the same command continues a stopped search to N. Trials cut short by Ctrl-C or a kill
are marked failed and their parameters asked again first, once each. A second search on
the same study or ``--out`` is refused while the first runs.

K_ext is searched as 1 − K_int: scaling both by λ scales ΔA like scaling K_p, K_n, K_D
and K_d by λ (eq. 2(c) is linear in the four), which are searched anyway.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import optuna
from tqdm import tqdm

from selfex_marl.agents.config import (
    ENVIRONMENT_TERMS,
    EXPECTED_SEEDINGS,
    EXPECTED_UPDATES,
    TIE_ON,
    SelfExConfig,
)
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.constrained import ReportSettings
from selfex_marl.experiments.run_store import CODE_PATHS, load_record, play_run, RunSpec
from selfex_marl.experiments.tables import net_travel
from selfex_marl.runtime.executor import Executor
from selfex_marl.provenance import check_study_versions
from selfex_marl.runtime.io import code_digest, write_json
from selfex_marl.runtime.pre_experiment import run_pre_experiment

STUDY_NAME = "selfex-search"
ROULETTE_CHOICES: tuple[int | None, ...] = (1, 2, 3, 5, 10, 20, None)


@dataclass(frozen=True)
class Param:
    """One searched SelfExConfig field: a float range (log or not) or a list of choices."""

    name: str
    low: float = 0.0
    high: float = 0.0
    log: bool = False
    choices: tuple[Any, ...] = ()

    def suggest(self, trial: optuna.Trial) -> Any:
        if self.choices:
            return trial.suggest_categorical(self.name, list(self.choices))
        return trial.suggest_float(self.name, self.low, self.high, log=self.log)


SPACE: tuple[Param, ...] = (
    Param("k_p", 0.05, 5.0, log=True),
    Param("k_n", 0.05, 5.0, log=True),
    Param("k_env", 0.05, 10.0, log=True),
    Param("k_decay", 0.01, 1.0, log=True),
    Param("k_int", 0.0, 1.0),
    Param("k_a", 0.5, 100.0, log=True),
    Param("initial_stimulus", -3.0, 3.0),
    Param("roulette_k", choices=ROULETTE_CHOICES),
    Param("tie_tolerance", 1e-6, 0.1, log=True),
    Param("tie_on", choices=TIE_ON),
    Param("expected_update", choices=EXPECTED_UPDATES),
    Param("energy_scaled_gain", choices=(False, True)),
    Param("expected_seeding", choices=EXPECTED_SEEDINGS),
    Param("environment_term", choices=ENVIRONMENT_TERMS),
)
"""What the search varies; every other SelfExConfig field keeps its default."""


def config_of(params: dict[str, Any], base: SelfExConfig | None = None) -> SelfExConfig:
    """The SelfExConfig of a trial's parameters (K_ext = 1 − K_int)."""
    values = dict(params)
    if "k_int" in values:
        values["k_ext"] = 1.0 - values["k_int"]
    return replace(base or SelfExConfig(), **values)


def params_of(config: SelfExConfig) -> dict[str, Any]:
    """The searched fields of ``config`` (to enqueue it as a trial)."""
    return {p.name: getattr(config, p.name) for p in SPACE}


def in_space(params: dict[str, Any]) -> bool:
    """Whether optuna accepts ``params`` as a point of :data:`SPACE`."""
    for p in SPACE:
        value = params[p.name]
        if p.choices and value not in p.choices:
            return False
        if not p.choices and not p.low <= value <= p.high:
            return False
    return True


OBJECTIVES = ("pareto", "constrained")
MEASURES = ("avg_delta_s", "net_travel")
CONSTRAINT = "energy_excess"
"""A constrained trial's constraint (``Trial.set_constraint``): mean EnC_tot − the energy limit, feasible when <= 0."""


def study_name(objective: str) -> str:
    """The optuna study of a search with ``objective``: one storage can hold one of each."""
    return STUDY_NAME if objective == "pareto" else f"{STUDY_NAME}-{objective}"


@dataclass(frozen=True)
class Objective:
    """What a study optimises.

    ``pareto``: two objectives, the mean EnC_tot down and the mean avgΔS up. ``constrained``:
    the mean ``measure`` (avgΔS or net travel) up, subject to mean EnC_tot <= ``energy_limit``
    (the headline's 1.02 × the cheapest pattern's, measured on the training seeds), with
    optuna's constraint handling (``Trial.set_constraint``: TPE ranks an infeasible trial
    below every feasible one, and among infeasible ones the smaller excess higher).
    """

    kind: str = "pareto"
    measure: str = "avg_delta_s"
    energy_limit: float = math.inf

    def __post_init__(self) -> None:
        if self.kind not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.kind!r}")
        if self.measure not in MEASURES:
            raise ValueError(f"the measure must be one of {MEASURES}, got {self.measure!r}")
        if self.constrained and not math.isfinite(self.energy_limit):
            raise ValueError(f"a constrained search needs a finite energy limit, got {self.energy_limit}")

    @property
    def constrained(self) -> bool:
        return self.kind == "constrained"

    @property
    def study_name(self) -> str:
        return study_name(self.kind)

    @property
    def directions(self) -> list[optuna.study.StudyDirection]:
        return [optuna.study.StudyDirection.MAXIMIZE] if self.constrained else DIRECTIONS


@dataclass(frozen=True)
class Settings:
    """What every run of a search shares."""

    physics: CreatureConfig
    seeds: tuple[int, ...]
    holdout_seeds: tuple[int, ...]
    intervals: int
    pre_experiment_key: str
    code: str
    objective: Objective = Objective()

    def spec(self, config: SelfExConfig, seed: int) -> RunSpec:
        return RunSpec("search", "selfex", seed, self.intervals, "table",
                       replace(self.physics, max_intervals=self.intervals), config, self.pre_experiment_key, self.code)

    def stored(self) -> dict[str, Any]:
        """What a resumed study must share (the code may change: runs are keyed by it)."""
        physics = asdict(self.physics)
        physics.pop("max_intervals")
        stored: dict[str, Any] = {"physics": physics, "seeds": list(self.seeds), "intervals": self.intervals}
        if self.objective.constrained:
            stored["objective"] = asdict(self.objective)
        return stored


def run_path(runs_dir: Path, spec: RunSpec) -> Path:
    return runs_dir / f"{spec.label}-seed{spec.seed}-{spec.key}.json"


def summarise(records: Sequence[dict[str, Any]], edge: float = 1.0) -> dict[str, Any]:
    """Means and σ (ddof = 1) over runs of EnC_tot, avgΔS and net travel (lengths in cube edges ``edge``),
    and the per-seed values."""
    import numpy as np

    values = {"energy": [r["result"]["energy"] for r in records],
              "avg_delta_s": [r["result"]["avg_delta_s"] / edge for r in records],
              "net_travel": [net_travel(r, edge) for r in records]}
    std = (lambda v: float(np.std(v, ddof=1)) if len(v) > 1 else math.nan)
    stats: dict[str, Any] = {"seeds": [r["spec"]["seed"] for r in records]}
    for name, column in values.items():
        stats.update({f"{name}_mean": float(np.mean(column)), f"{name}_std": std(column)})
    return {**stats, **values}


def _broken(record: dict[str, Any]) -> str | None:
    result = record["result"]
    return result["failure"] or result["physics_error"]


DIRECTIONS = [optuna.study.StudyDirection.MINIMIZE, optuna.study.StudyDirection.MAXIMIZE]
"""EnC_tot down, avgΔS up."""
REQUEUED_FROM = "requeued_from"
"""User attribute of a trial asked again: the number of the trial cut short."""


def open_study(storage: str | optuna.storages.BaseStorage, settings: Settings, seed: int,
               allow_version_mix: bool = False) -> optuna.Study:
    """Creates or loads the study; checks a loaded one is a search run with the same settings and versions.

    Call it holding the study (``selfex search`` holds
    :func:`~selfex_marl.cli.storage.study_lock`): its running trials are then a stopped
    process's, and are asked again.

    The study is named after the objective (:attr:`Objective.study_name`), so one storage
    can hold a Pareto and a constrained search.

    Raises:
        ValueError: the stored study is not a search (other objectives, or settings that are
            not a mapping), or its physics, seeds, intervals or objective differ.
        VersionMismatch: it was made with other MuJoCo or numpy versions (unless ``allow_version_mix``).
    """
    where = storage if isinstance(storage, str) else getattr(storage, "url", "the storage")
    objective = settings.objective
    name = objective.study_name
    study = optuna.create_study(storage=storage, study_name=name,
                                directions=[d.name.lower() for d in objective.directions], load_if_exists=True)
    if study.directions != objective.directions:
        raise ValueError(f"study {name!r} in {where} is not a search (its objectives are "
                         f"{[d.name.lower() for d in study.directions]}); use another --out or --storage")
    stored = study.user_attrs.get("settings")
    if stored is None:
        study.set_user_attr("settings", settings.stored())
    elif not isinstance(stored, dict):
        raise ValueError(f"study {name!r} in {where} is not a search (its settings are a "
                         f"{type(stored).__name__}); use another --out or --storage")
    elif stored != settings.stored():
        changed = sorted(k for k in {*stored, *settings.stored()} if stored.get(k) != settings.stored().get(k))
        raise ValueError(f"the study in {where} was run with other {', '.join(changed)}; "
                         f"use another --out or --storage")
    check_study_versions(study, f"the study in {storage}", allow_version_mix)
    requeue_unfinished(study)
    if not study.trials:
        study.enqueue_trial(params_of(SelfExConfig()), user_attrs={"reference": "default config"})
    study.sampler = optuna.samplers.TPESampler(seed=seed + len(study.trials), constant_liar=True,
                                               multivariate=True)
    return study


def requeue_unfinished(study: optuna.Study, numbers: Sequence[int] | None = None) -> int:
    """Marks running trials (all, or ``numbers``) failed and asks their parameters again first.

    A call cut short (a second Ctrl-C) and repeated asks each trial again once: the trial
    asked again names the one it replaces (:data:`REQUEUED_FROM`).
    """
    waiting = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.WAITING,))
    queued = {t.user_attrs.get(REQUEUED_FROM) for t in waiting}
    count = 0
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        if numbers is not None and trial.number not in numbers:
            continue
        if trial.params and trial.number not in queued:
            study.enqueue_trial(trial.params, user_attrs={**trial.user_attrs, REQUEUED_FROM: trial.number},
                                skip_if_exists=False)
        study.tell(trial.number, state=optuna.trial.TrialState.FAIL)
        count += 1
    return count


class _Trial:
    """A trial in flight: its runs, and what has come back."""

    def __init__(self, trial: optuna.Trial, config: SelfExConfig, specs: list[tuple[RunSpec, Path]]) -> None:
        self.trial, self.config, self.specs = trial, config, specs
        self.records: dict[int, dict[str, Any]] = {}
        self.errors: list[str] = []

    @property
    def done(self) -> bool:
        return len(self.records) + len(self.errors) == len(self.specs)


def optimise(study: optuna.Study, settings: Settings, executor: Executor, runs_dir: Path, trials: int,
             cache_dir: Path | None, progress: bool = True) -> int:
    """Adds trials until ``trials`` are complete; returns how many this call completed.

    Raises:
        KeyboardInterrupt: after stopping the executor and requeueing the trials in flight.
        RuntimeError: more than max(10, trials) trials failed in this call.
    """
    start = len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)))
    done, failed = start, 0
    bar = tqdm(total=trials, initial=min(done, trials), desc="search", unit="trial", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)
    flying: dict[int, _Trial] = {}
    futures: dict[Future, tuple[_Trial, RunSpec, Path]] = {}
    try:
        while done < trials or flying:
            while len(futures) < executor.workers and done + len(flying) < trials:
                trial = study.ask()
                config = config_of({p.name: p.suggest(trial) for p in SPACE})
                entry = _Trial(trial, config, [])
                for seed in settings.seeds:
                    spec = settings.spec(config, seed)
                    path = run_path(runs_dir, spec)
                    entry.specs.append((spec, path))
                    record = load_record(path, spec.key)
                    if record is not None:
                        entry.records[seed] = record
                    else:
                        futures[executor.submit(play_run, spec, str(cache_dir) if cache_dir else None)] = (
                            entry, spec, path)
                flying[trial.number] = entry
                if entry.done:
                    break
            finished = [entry for entry in flying.values() if entry.done]
            if not finished:
                ready, _ = wait(futures, return_when=FIRST_COMPLETED)
                for future in ready:
                    entry, spec, path = futures.pop(future)
                    try:
                        record = future.result()
                    except Exception as exc:  # a broken run fails its trial, not the search
                        entry.errors.append(f"seed {spec.seed}: {type(exc).__name__}: {exc}")
                        continue
                    write_json(path, record)
                    entry.records[spec.seed] = record
                finished = [entry for entry in flying.values() if entry.done]
            for entry in finished:
                del flying[entry.trial.number]
                if _tell(study, settings, entry):
                    done += 1  # counted here: reading every trial back after each one grows with the study
                else:
                    failed += 1
                    if failed > max(10, trials):  # e.g. every setting blows the physics up
                        raise RuntimeError(f"{failed} trials failed in this call; see the study's 'errors' attributes")
                bar.update(max(0, min(done, trials) - bar.n))
    except KeyboardInterrupt:
        executor.stop()
        requeue_unfinished(study, list(flying))
        bar.close()
        raise
    bar.close()
    return done - start


def _tell(study: optuna.Study, settings: Settings, entry: _Trial) -> bool:
    """Tells the study the trial's means (True), or that it failed (False)."""
    broken = [f"seed {seed}: {why}" for seed, r in entry.records.items() if (why := _broken(r))]
    errors = entry.errors + broken
    if errors:
        entry.trial.set_user_attr("errors", errors)
        study.tell(entry.trial, state=optuna.trial.TrialState.FAIL)
        tqdm.write(f"trial {entry.trial.number} failed: {errors[0]}", file=sys.stderr)
        return False
    stats = summarise([entry.records[spec.seed] for spec, _ in entry.specs], settings.physics.cube_edge)
    entry.trial.set_user_attr("train", stats)
    objective = settings.objective
    if objective.constrained:
        entry.trial.set_constraint(CONSTRAINT, stats["energy_mean"] - objective.energy_limit)
        told = study.tell(entry.trial, stats[f"{objective.measure}_mean"])
    else:
        told = study.tell(entry.trial, [stats["energy_mean"], stats["avg_delta_s_mean"]])
    return told.state == optuna.trial.TrialState.COMPLETE  # optuna fails a trial whose values it refuses


REPORT_FILES = {"pareto": ("best.json", "pareto.csv", "front.png"),
                "constrained": ("best.json", "search.md", "convergence.csv", "convergence.png")}
"""What ``search`` writes in ``--out`` besides ``runs/``, by objective."""
LOCK_FILE = ".search.lock"
"""Under ``--out``: held (``flock``) while a search writes there; a second one is refused."""


@dataclass(frozen=True)
class Lane:
    """What one ``selfex search`` is asked for (the CLI checks it and builds it)."""

    objective: str
    measure: str
    seeds: tuple[int, ...]
    holdout_seeds: tuple[int, ...]
    intervals: int
    trials: int
    sampler_seed: int
    report: ReportSettings
    upper_bound: dict[str, Any] | None = None
    cache_dir: Path | None = None


def run(out: Path, physics: CreatureConfig, lane: Lane, storage: optuna.storages.BaseStorage, where: str,
        executor: Executor, allow_version_mix: bool = False, progress: bool = True) -> str:
    """The search end to end, in an ``out`` that :func:`~selfex_marl.experiments.run_store.prepare_out`
    made and on a study the caller holds (:func:`~selfex_marl.cli.storage.study_lock`):
    trials, then the report (:mod:`~selfex_marl.experiments.search_report` for a Pareto search,
    :mod:`~selfex_marl.experiments.constrained` for a constrained one). Returns the report's summary.

    Raises:
        KeyboardInterrupt: finished trials and runs are kept; the same call resumes.
    """
    from selfex_marl.experiments import constrained, search_report

    runs_dir = out / "runs"  # made by run_store.prepare_out, before the caller locked --out
    pre = run_pre_experiment(physics, SelfExConfig(), cache_dir=lane.cache_dir)
    settings = Settings(physics, lane.seeds, lane.holdout_seeds, lane.intervals, pre.key, code_digest(CODE_PATHS))
    if lane.objective == "constrained":
        patterns = constrained.pattern_measures(settings, lane.seeds, lane.intervals, executor, runs_dir,
                                                lane.cache_dir, progress)
        settings = replace(settings, objective=Objective("constrained", lane.measure,
                                                         constrained.energy_limit(patterns)))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = open_study(storage, settings, lane.sampler_seed, allow_version_mix)
    print(f"search ({lane.objective}): {lane.trials} trials x {len(settings.seeds)} seeds x {lane.intervals} "
          f"intervals on {executor.describe()}; study {where}")
    added = optimise(study, settings, executor, runs_dir, lane.trials, lane.cache_dir, progress)
    print(f"{added} trials completed now")
    if lane.objective == "constrained":
        return constrained.write_report(out, study, settings, lane.report, executor, runs_dir, lane.cache_dir,
                                        patterns, progress)
    return search_report.write_report(out, study, settings, executor, runs_dir, lane.cache_dir, lane.upper_bound,
                                      progress)
