"""What a search of SelfEx's constants is over, and what its runs share: the space
(:data:`SPACE`), the objective (:class:`Objective`), the command's settings
(:class:`Settings`, ``selfex search``'s options), what every run of a search shares
(:class:`Runs`, made of the settings once the pre-experiment and the objective's energy
limit are known) and the means over seeds.

The search (:mod:`~selfex_marl.experiments.search.study`) and its two reports
(:mod:`~selfex_marl.experiments.search.pareto` for a Pareto search,
:mod:`~selfex_marl.experiments.search.constrained` for a constrained one) stand on this module,
which imports none of them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import optuna

from selfex_marl.agents.config import (
    ENVIRONMENT_TERMS,
    EXPECTED_SEEDINGS,
    EXPECTED_UPDATES,
    TIE_ON,
    SelfExConfig,
)
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.common.run_store import RunSpec
from selfex_marl.experiments.common.starts import StartNoise, check_seeds
from selfex_marl.experiments.common.tables import net_travel

DIRECTIONS = [optuna.study.StudyDirection.MINIMIZE, optuna.study.StudyDirection.MAXIMIZE]
"""EnC_tot down, avgΔS up."""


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
DEFAULT_SEEDS = {"pareto": (0, 1, 2), "constrained": tuple(range(100, 105))}
"""The training seeds of each objective when ``--seeds`` is not given."""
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
class Settings(StartNoise):
    """What one ``selfex search`` is asked for: its options (each field's docstring, first
    paragraph, is its ``--help``), the seeds, lengths and finalists of the constrained search's
    validation and test phases among them.

    Raises:
        ValueError: naming the first setting out of range, or seed sets that must be apart and
            are not (:meth:`relations`).
    """

    objective: str = "pareto"
    """Pareto: EnC_tot down and avgΔS up; constrained: --measure up under the headline's EnC_tot <= 1.02 × the cheapest pattern's."""
    measure: str = "avg_delta_s"
    """Constrained: the measure maximised."""
    trials: int = 1
    """Completed trials wanted in the study."""
    seeds: tuple[int, ...] | None = None
    """Training seeds (pareto: 0,1,2; constrained: 100-104).

    None: :data:`DEFAULT_SEEDS` of the objective (:attr:`training_seeds`)."""
    holdout_seeds: tuple[int, ...] = tuple(range(10, 20))
    """Pareto: seeds of the front."""
    validation_seeds: tuple[int, ...] = tuple(range(200, 210))
    """Constrained: the pick's seeds."""
    test_seeds: tuple[int, ...] = tuple(range(20))
    """Constrained: the report's seeds."""
    finalists: int = 10
    """Constrained: trials run on validation."""
    report_intervals: int = 50
    """Constrained: intervals of the validation and test runs."""
    start_noise: float | None = None
    """None given: pareto, --physics's; constrained, 1."""
    intervals: int = 50
    """Intervals per training run."""
    sampler_seed: int = 0
    """Seeds TPE."""
    upper_bound: dict[str, Any] | None = None
    """Pareto: the best fixed mix found, plotted beside the front (``fixed_mix.read_best`` of a
    ``fixed_mix.json``, ``--upper-bound``; None: none)."""
    cache_dir: Path | None = None
    """The pre-experiment's cache folder (None: the default; ``--cache-dir``, as every command's)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.objective not in OBJECTIVES:
            raise ValueError(f"--objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.measure not in MEASURES:
            raise ValueError(f"--measure must be one of {MEASURES}, got {self.measure!r}")
        if self.seeds is not None:
            check_seeds("--seeds", self.seeds)
        for name in ("holdout_seeds", "validation_seeds", "test_seeds"):
            check_seeds(f"--{name.replace('_', '-')}", getattr(self, name))
        for name in ("trials", "finalists", "report_intervals", "intervals"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be an int >= 1, got {value!r}")
        if isinstance(self.sampler_seed, bool) or not isinstance(self.sampler_seed, int):
            raise ValueError(f"--sampler-seed must be an int, got {self.sampler_seed!r}")
        self.relations()

    def relations(self) -> None:
        """Refuses hold-out seeds (pareto) that repeat training seeds, or (constrained) two of the
        training, validation and test seeds that share a seed."""
        seeds = self.training_seeds
        if self.objective == "pareto":
            if shared := sorted(set(seeds) & set(self.holdout_seeds)):
                raise ValueError(f"--holdout-seeds must not repeat training seeds: {shared}")
            return
        sets = {"--seeds": set(seeds), "--validation-seeds": set(self.validation_seeds),
                "--test-seeds": set(self.test_seeds)}
        names = list(sets)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                if shared := sorted(sets[a] & sets[b]):
                    raise ValueError(f"{a} and {b} must be apart, both have {shared}")

    @property
    def training_seeds(self) -> tuple[int, ...]:
        """``seeds``, or the objective's default ones."""
        return self.seeds if self.seeds is not None else DEFAULT_SEEDS[self.objective]

    def on(self, physics: CreatureConfig) -> CreatureConfig:
        """``physics`` starting at ``start_noise``; none given, a Pareto search keeps the physics'
        ``reset_noise_scale`` and a constrained one starts at 1, each seed its own start."""
        if self.start_noise is None and self.objective == "constrained":
            return replace(physics, reset_noise_scale=1.0)
        return super().on(physics)

    def stored_report(self) -> dict[str, Any]:
        """What a constrained search's report files record of its validation and test phases."""
        return {"validation_seeds": self.validation_seeds, "test_seeds": self.test_seeds,
                "intervals": self.report_intervals, "finalists": self.finalists}


@dataclass(frozen=True)
class Runs:
    """What every run of a search shares: the physics, seeds and length, the pre-experiment and
    the sources that run it, and the objective (with its energy limit, once measured)."""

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
        """What a resumed study must share (the code may change: runs are keyed by it), as
        JSON gives it back."""
        physics = asdict(self.physics)
        physics.pop("max_intervals")
        stored: dict[str, Any] = {"physics": physics, "seeds": list(self.seeds), "intervals": self.intervals}
        if self.objective.constrained:
            stored["objective"] = asdict(self.objective)
        return json.loads(json.dumps(stored))


def summarise(records: Sequence[dict[str, Any]], edge: float = 1.0) -> dict[str, Any]:
    """Means and σ (ddof = 1) over runs of EnC_tot, avgΔS and net travel (lengths in cube edges ``edge``),
    and the per-seed values."""
    values = {"energy": [r["result"]["energy"] for r in records],
              "avg_delta_s": [r["result"]["avg_delta_s"] / edge for r in records],
              "net_travel": [net_travel(r, edge) for r in records]}
    std = (lambda v: float(np.std(v, ddof=1)) if len(v) > 1 else math.nan)
    stats: dict[str, Any] = {"seeds": [r["spec"]["seed"] for r in records]}
    for name, column in values.items():
        stats.update({f"{name}_mean": float(np.mean(column)), f"{name}_std": std(column)})
    return {**stats, **values}
