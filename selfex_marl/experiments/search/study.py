"""The search (``selfex search``): does any setting of SelfEx's constants and readings reach the headline?

A multi-objective optuna study (TPE) over SelfEx's constants and the switches of its
open readings (:data:`SPACE`): minimise the mean EnC_tot, maximise the mean avgΔS over
the training seeds (``--seeds``), every run ``--intervals`` intervals. Then every
Pareto-optimal trial, and the default configuration, run on the held-out seeds
(``--holdout-seeds``), and the patterns once (they are deterministic): ``DIR/pareto.csv``,
``DIR/front.png`` and ``DIR/best.json`` (:mod:`~selfex_marl.experiments.search.pareto`).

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

import sys
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import replace
from pathlib import Path
from typing import Any

import optuna
from tqdm import tqdm

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig, settings_changes
from selfex_marl.experiments.search import constrained
from selfex_marl.experiments.search import pareto as pareto_report
from selfex_marl.experiments.common.run_store import CODE_PATHS, RunSpec, load_record, play_run, run_path
from selfex_marl.experiments.search.space import (
    CONSTRAINT,
    SPACE,
    Objective,
    Runs,
    Settings,
    config_of,
    params_of,
    summarise,
)
from selfex_marl.runtime.executor import Executor
from selfex_marl.provenance import check_study_versions
from selfex_marl.runtime.io import code_digest, write_json
from selfex_marl.runtime.pre_experiment import run_pre_experiment

def _broken(record: dict[str, Any]) -> str | None:
    result = record["result"]
    return result["failure"] or result["physics_error"]


REQUEUED_FROM = "requeued_from"
"""User attribute of a trial asked again: the number of the trial cut short."""


def open_study(storage: str | optuna.storages.BaseStorage, runs: Runs, seed: int,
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
    objective = runs.objective
    name = objective.study_name
    study = optuna.create_study(storage=storage, study_name=name,
                                directions=[d.name.lower() for d in objective.directions], load_if_exists=True)
    if study.directions != objective.directions:
        raise ValueError(f"study {name!r} in {where} is not a search (its objectives are "
                         f"{[d.name.lower() for d in study.directions]}); use another --out or --storage")
    stored = study.user_attrs.get("settings")
    if stored is None:
        study.set_user_attr("settings", runs.stored())
    elif not isinstance(stored, dict):
        raise ValueError(f"study {name!r} in {where} is not a search (its settings are a "
                         f"{type(stored).__name__}); use another --out or --storage")
    elif changed := settings_changes(stored, runs.stored(), config="physics"):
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


def optimise(study: optuna.Study, runs: Runs, executor: Executor, runs_dir: Path, trials: int,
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
                for seed in runs.seeds:
                    spec = runs.spec(config, seed)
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
                if _tell(study, runs, entry):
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


def _tell(study: optuna.Study, runs: Runs, entry: _Trial) -> bool:
    """Tells the study the trial's means (True), or that it failed (False)."""
    broken = [f"seed {seed}: {why}" for seed, r in entry.records.items() if (why := _broken(r))]
    errors = entry.errors + broken
    if errors:
        entry.trial.set_user_attr("errors", errors)
        study.tell(entry.trial, state=optuna.trial.TrialState.FAIL)
        tqdm.write(f"trial {entry.trial.number} failed: {errors[0]}", file=sys.stderr)
        return False
    stats = summarise([entry.records[spec.seed] for spec, _ in entry.specs], runs.physics.cube_edge)
    entry.trial.set_user_attr("train", stats)
    objective = runs.objective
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


def run(out: Path, physics: CreatureConfig, settings: Settings, storage: optuna.storages.BaseStorage, where: str,
        executor: Executor, allow_version_mix: bool = False, progress: bool = True) -> str:
    """The search end to end, in an ``out`` that :func:`~selfex_marl.experiments.common.run_store.prepare_out`
    made and on a study the caller holds (:func:`~selfex_marl.cli.storage.study_lock`):
    trials, then the report (:mod:`~selfex_marl.experiments.search.pareto` for a Pareto search,
    :mod:`~selfex_marl.experiments.search.constrained` for a constrained one). ``physics`` starts as
    ``settings.start_noise`` says (:meth:`Settings.on`). Returns the report's summary.

    Raises:
        KeyboardInterrupt: finished trials and runs are kept; the same call resumes.
    """
    runs_dir = out / "runs"  # made by run_store.prepare_out, before the caller locked --out
    physics = settings.on(physics)
    seeds = settings.training_seeds
    pre = run_pre_experiment(physics, SelfExConfig(), cache_dir=settings.cache_dir)
    runs = Runs(physics, seeds, settings.holdout_seeds, settings.intervals, pre.key, code_digest(CODE_PATHS))
    if settings.objective == "constrained":
        patterns = constrained.pattern_measures(runs, seeds, settings.intervals, executor, runs_dir,
                                                settings.cache_dir, progress)
        runs = replace(runs, objective=Objective("constrained", settings.measure, constrained.energy_limit(patterns)))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = open_study(storage, runs, settings.sampler_seed, allow_version_mix)
    print(f"search ({settings.objective}): {settings.trials} trials x {len(seeds)} seeds x {settings.intervals} "
          f"intervals on {executor.describe()}; study {where}")
    added = optimise(study, runs, executor, runs_dir, settings.trials, settings.cache_dir, progress)
    print(f"{added} trials completed now")
    if settings.objective == "constrained":
        return constrained.write_report(out, study, runs, settings, executor, runs_dir, patterns, progress)
    return pareto_report.write_report(out, study, runs, executor, runs_dir, settings.cache_dir,
                                      settings.upper_bound, progress)
