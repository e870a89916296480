"""The learned controller compared on the same starts (``selfex compare-learned``): the
energy budget held, what talking is worth, the learned policies against every other
controller, and one policy for any length.

Arms: each ``--arm NAME=FILE[,FILE...]`` is a group of policy files (``selfex train``'s
``policy.npz``), one per training seed, e.g. the communicating arm (message width 4) and
the silent one (width 0) of ``scripts/train-learned``; a FILE may be a glob
(``OUT/width4-seed*/policy.npz``). Every policy, and every other controller, runs from
the same test starts: seeds ``--seeds`` (0-19), each its own jittered start
(``reset_noise_scale`` ``--start-noise``, 1), none of them a training seed of any policy
(refused). What it runs:

* on the creature of ``--physics`` (10 cubes) for ``--intervals`` (50): every policy;
  every policy that talks with its messages zeroed (``"mute": true``); SelfEx with the
  constants of ``--selfex``/``--selfex-config`` (the paper's by default), SelfEx with a
  ``best.json``'s (``--best``), the best fixed mix found (``--fixed-mix``), Table 1's
  five patterns and the phase oscillator (``--oscillator``; not importable: refused, not
  left out);
* the energy budget's check: every policy for ``--budget-intervals`` (200), same starts;
* at each of ``--lengths`` cubes (5, 10, 20, 40, 80): every policy (not retrained),
  SelfEx and the oscillator;
* robustness (``--robustness``, all three by default; ``none``: left out), on the
  creature of ``--physics`` for ``--intervals``, every policy and SelfEx (the constants
  of ``--selfex``): ``fault``, a lost neighbour: over tcp, one process per unit, unit
  ``--fault-unit``'s (4) process killed at the start of interval ``--fault-interval``
  (10), as ``selfex run --transport tcp --inject-fault kill:unit_4@10``; ``perturbed``:
  perturbations on (``--perturbation-probability`` 0.1 per clock phase, of
  ``--perturbation-strength``, the config's default 2); ``walls``: the small arena of
  ``selfex walls`` (``--small-arena``; by default its walls 6 edges from the straight
  chain's ends: 24 edges at 10 cubes), with the share of intervals at a wall. Each
  beside the same policy's undisturbed run on the same starts: the paired difference.

Intervals (95 %, percentile bootstrap, 10 000 resamples:
:mod:`~selfex_marl.experiments.common.statistics`):

* a policy, or any other controller: the mean over the starts, the starts resampled;
* an arm: the mean over its policies of each one's mean over the starts, the policies
  (training seeds) and the starts resampled apart
  (:func:`~selfex_marl.experiments.common.statistics.crossed_interval`);
* arm − arm and arm − a comparator: the same, each arm's policies resampled on their
  own, one draw of the starts for both (paired by start;
  :func:`~selfex_marl.experiments.common.statistics.crossed_difference_interval`);
* a policy − a comparator, and a policy − itself muted: the per-start differences
  resampled (paired;
  :func:`~selfex_marl.experiments.common.statistics.paired_difference_interval`);
  an arm − itself muted: the per-policy, per-start differences, crossed;
* a policy (or SelfEx) under a robustness condition − itself undisturbed: the per-start
  differences resampled (paired); an arm's: the per-policy, per-start differences, crossed.

A start where a run failed (a physics blow-up) is left out of every comparison that
needs it (the starts each one used are recorded). Runs are cached under ``OUT/runs`` by
the run store (each keyed by everything it depends on, a policy by its weights): a
stopped comparison resumes, and a policy retrained under the same path is run again.
Writes ``OUT/comparison.json`` (every run's measures and every summary, with the
provenance), ``OUT/comparison.md`` (the tables) and ``OUT/training.png`` (every policy's
training curve: the history its file holds, the rows ``selfex train`` writes to
``training.json`` too; else the ``training.json`` beside it).
"""

from __future__ import annotations

import json
import logging
import math
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.agents.learned import load_policy
from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.experiments.common.obstacles import at_wall_share, small_arena
from selfex_marl.experiments.common.run_store import (
    CODE_PATHS,
    LONG,
    TABLE,
    TCP_CODE_PATHS,
    RunSpec,
    controller_code,
    prepare_out,
    remove_stale,
    run_all,
    split_cached,
)
from selfex_marl.experiments.common.starts import StartNoise, check_seeds
from selfex_marl.experiments.common.statistics import (
    crossed_difference_interval,
    crossed_interval,
    mean_interval,
    paired_difference_interval,
)
from selfex_marl.experiments.common.tables import header_lines
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.io import code_digest, ensure_writable, exclusive_lock, write_result, write_text
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.runtime.registry import UnknownController, resolve_controller

LOG = logging.getLogger(__name__)

OSCILLATOR = "phase_oscillator:make_agents"
"""The example phase oscillator (``PYTHONPATH=examples/phase_oscillator``)."""
MEASURES = ("energy", "avg_delta_s", "net_travel")
"""Per run, per interval: EnC_tot, avgΔS (cube edges), net travel (cube edges)."""
MEASURE_NAMES = {"energy": "EnC_tot", "avg_delta_s": "avgΔS", "net_travel": "net travel"}
DIGITS = {"energy": 2, "avg_delta_s": 3, "net_travel": 3}
ARM_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
LOCK_FILE = ".compare-learned.lock"
"""Under ``--out``: held while a comparison writes there; a second one is refused."""
SELFEX, BEST, MIX, OSC = "SelfEx", "SelfEx-best", "fixed-mix", "oscillator"
"""Run labels of the comparators that are not patterns."""
TITLES = {SELFEX: "SelfEx", BEST: "SelfEx, constrained search's best", MIX: "best fixed mix found",
          OSC: "phase oscillator", **{name: name for name in PATTERN_NAMES}}
CONDITIONS = {"fault": "a lost neighbour", "perturbed": "perturbations on", "walls": "the small arena"}
"""The robustness section's conditions (``--robustness``: all, in this order, by default; run and reported
in the order given)."""
DEFAULT_PERTURBATION_STRENGTH: float = CreatureConfig.__dataclass_fields__["perturbation_strength"].default
TRAINING_FIELDS = ("generations", "population", "episodes", "intervals", "objective", "energy_budget", "hidden",
                   "sigma", "start_noise", "episodes_run")
"""What a fair ablation holds equal between its policies (the width and the seed apart)."""


@dataclass(frozen=True)
class Arm:
    """A named group of policy files, one per training seed.

    Raises:
        ValueError: a name that is not a word (letters, digits, ``_``, a letter first), no file, or a file twice.
    """

    name: str
    policies: tuple[Path, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not ARM_NAME.fullmatch(self.name):
            raise ValueError(f"--arm: an arm's name is a word (letters, digits, _; a letter first), got {self.name!r}")
        object.__setattr__(self, "policies", tuple(Path(p) for p in self.policies))
        if not self.policies:
            raise ValueError(f"--arm {self.name}: no policy file")
        if len(set(self.policies)) != len(self.policies):
            raise ValueError(f"--arm {self.name}: a policy file given twice")

    def text(self) -> str:
        """The arm as ``--arm`` reads it."""
        return f"{self.name}={','.join(map(str, self.policies))}"


@dataclass(frozen=True)
class Settings(StartNoise):
    """What ``selfex compare-learned`` runs: its options (each field's docstring, first paragraph,
    is its ``--help``; ``start_noise`` is :class:`StartNoise`'s).

    Raises:
        ValueError: naming the first setting out of range.
    """

    arm: tuple[Arm, ...] = ()
    """An arm: NAME=FILE[,FILE...], one policy.npz per training seed (a FILE may be a glob, quoted: 'OUT/width4-seed*/policy.npz'); repeat for each arm.

    The field holds every arm, compared in the order given (the first minus the second, ...);
    :attr:`arms` is the same tuple."""
    seeds: tuple[int, ...] = tuple(range(20))
    """Test starts: every controller runs from each seed's jittered start (none may be a training seed)."""
    intervals: int = 50
    """Intervals per run (Table 2's 50)."""
    budget_intervals: int = 200
    """Intervals of the energy budget's check: every policy again, from the same starts."""
    energy_limit: float = 1.02
    """EnC_tot per cube the budget's check allows (1.02: 10.20 on 10 cubes)."""
    lengths: tuple[int, ...] = (5, 10, 20, 40, 80)
    """Chain lengths (cubes) every policy, SelfEx and the oscillator run at ('none': no such runs)."""
    best: SelfExConfig | None = None
    """A best.json of selfex search: SelfEx with its constants runs too.

    The field holds those constants (None: no such row)."""
    oscillator: str | None = OSCILLATOR
    """The phase oscillator's controller (importable with PYTHONPATH=examples/phase_oscillator; 'none': no oscillator rows)."""
    mix: Any = None
    """The (n, 2, 3) forces of the best fixed mix found (the command line reads ``--fixed-mix``; None: no row)."""
    cache_dir: Path | None = None
    """SelfEx's pre-experiment cache folder (None: the default)."""
    robustness: tuple[str, ...] = tuple(CONDITIONS)
    """The robustness section's conditions, comma-separated: fault (a lost neighbour over tcp), perturbed (perturbations on), walls (the small arena); 'none': no such section.

    Each runs every policy and SelfEx from the same starts, beside their undisturbed runs."""
    fault_unit: int = 4
    """The unit whose process the fault condition kills (unit_4, as --inject-fault kill:unit_4@10); below the creature's cubes."""
    fault_interval: int = 10
    """The interval at whose start the fault condition kills it (0: before the first observation); below --intervals."""
    perturbation_probability: float = 0.1
    """The perturbed condition's chance, per clock phase, of an angular impulse on one random unit (in (0, 1])."""
    perturbation_strength: float = DEFAULT_PERTURBATION_STRENGTH
    """The perturbed condition's impulse (N·m·s; the config's default).

    Where ``--physics`` sets perturbations itself, the undisturbed runs have them too."""
    small_arena: float | None = None
    """The walls condition's arena side (cube edges; default, none: the walls study's small arena, its walls 6 edges from the straight chain's ends, 24 at 10 cubes)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.arm, tuple) or not all(isinstance(arm, Arm) for arm in self.arm):
            raise ValueError(f"--arm: arms must be NAME=FILE[,FILE...], got {self.arm!r}")
        check_seeds("--seeds", self.seeds)
        for name in ("intervals", "budget_intervals"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be an int >= 1, got {value!r}")
        limit = self.energy_limit
        if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not (math.isfinite(limit) and limit > 0):
            raise ValueError(f"--energy-limit must be a finite number > 0, got {limit!r}")
        lengths = self.lengths
        if not isinstance(lengths, tuple) or len(set(lengths)) != len(lengths) or not all(
                isinstance(n, int) and not isinstance(n, bool) and 2 <= n <= 100 for n in lengths):
            raise ValueError(f"--lengths must be distinct ints in 2..100 (cubes), or none, got {lengths!r}")
        if self.oscillator is not None and (not isinstance(self.oscillator, str) or not self.oscillator.strip()):
            raise ValueError(f"--oscillator must be a controller's name, or none, got {self.oscillator!r}")
        conditions = self.robustness
        if not isinstance(conditions, tuple) or len(set(conditions)) != len(conditions) or not set(conditions) <= set(
                CONDITIONS):
            raise ValueError(f"--robustness must be distinct conditions of {', '.join(CONDITIONS)}, or none, "
                             f"got {conditions!r}")
        for name in ("fault_unit", "fault_interval"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be an int >= 0, got {value!r}")
        chance = self.perturbation_probability
        if isinstance(chance, bool) or not isinstance(chance, (int, float)) or not 0 < chance <= 1:
            raise ValueError(f"--perturbation-probability must be a number in (0, 1], got {chance!r}")
        strength = self.perturbation_strength
        if isinstance(strength, bool) or not isinstance(strength, (int, float)) or not (
                math.isfinite(strength) and strength > 0):
            raise ValueError(f"--perturbation-strength must be a finite number > 0, got {strength!r}")
        side = self.small_arena
        if side is not None and (isinstance(side, bool) or not isinstance(side, (int, float))
                                 or not (math.isfinite(side) and side > 0)):
            raise ValueError(f"--small-arena must be a finite number > 0 (cube edges), or none, got {side!r}")
        self.relations()

    @property
    def arms(self) -> tuple[Arm, ...]:
        """Every arm (the field ``arm``, named for its option ``--arm``, given once per arm)."""
        return self.arm

    def relations(self) -> None:
        """At least one arm, the names distinct, no file in two arms (checked once every option is read)."""
        if not self.arms:
            raise ValueError("--arm: give at least one arm, NAME=FILE[,FILE...]")
        names = [arm.name for arm in self.arms]
        if len(set(names)) != len(names):
            raise ValueError(f"--arm: arm names must be distinct, got {names}")
        files = [path for arm in self.arms for path in arm.policies]
        if len(set(files)) != len(files):
            raise ValueError(f"--arm: a policy file is in two arms: {sorted({str(p) for p in files if files.count(p) > 1})}")
        if "fault" in self.robustness and self.fault_interval >= self.intervals:
            raise ValueError(f"--fault-interval {self.fault_interval} is not inside a run of --intervals "
                             f"{self.intervals} (0..{self.intervals - 1}); or leave the fault out with --robustness")

    def fault(self) -> str:
        """The fault condition's fault, as ``--inject-fault`` reads it: ``kill:unit_4@10``."""
        return f"kill:unit_{self.fault_unit}@{self.fault_interval}"

    def condition_physics(self, physics: CreatureConfig, condition: str) -> CreatureConfig:
        """The creature of a robustness condition (``fault``'s is ``physics``: the fault is the run's).

        Raises:
            ValueError: naming ``--small-arena`` where the arena cannot hold the creature.
        """
        if condition == "perturbed":
            return replace(physics, perturbation_probability=float(self.perturbation_probability),
                           perturbation_strength=float(self.perturbation_strength))
        if condition == "walls":
            side = small_arena(physics) if self.small_arena is None else float(self.small_arena)
            try:
                return replace(physics, arena_size=side * physics.cube_edge)
            except ConfigError as exc:
                raise ValueError(f"--small-arena {side:g}: {exc}") from None
        return physics

    def check_creature(self, physics: CreatureConfig) -> None:
        """The robustness settings against the creature: the fault's unit one of its cubes, the arena
        big enough for it.

        Raises:
            ValueError: naming ``--fault-unit`` or ``--small-arena``.
        """
        if "fault" in self.robustness and self.fault_unit >= physics.n_units:
            raise ValueError(f"--fault-unit {self.fault_unit}: the creature has {physics.n_units} cubes, unit_0.."
                             f"unit_{physics.n_units - 1}; or leave the fault out with --robustness")
        if "walls" in self.robustness:
            self.condition_physics(physics, "walls")

    def stored(self) -> dict[str, Any]:
        """The settings as ``comparison.json`` records them."""
        return {"arms": {arm.name: [str(p) for p in arm.policies] for arm in self.arms}, "seeds": list(self.seeds),
                "intervals": self.intervals, "budget_intervals": self.budget_intervals,
                "energy_limit": self.energy_limit, "lengths": list(self.lengths), "start_noise": self.start_noise,
                "best": None if self.best is None else asdict(self.best), "oscillator": self.oscillator,
                "fixed_mix": None if self.mix is None else np.asarray(self.mix).tolist(),
                "robustness": list(self.robustness), "fault_unit": self.fault_unit,
                "fault_interval": self.fault_interval, "perturbation_probability": self.perturbation_probability,
                "perturbation_strength": self.perturbation_strength, "small_arena": self.small_arena}


@dataclass(frozen=True)
class LoadedPolicy:
    """A policy of an arm, read: its run label, options (weights inline) and how it was trained."""

    arm: str
    label: str
    """What the tables call it: ``ARM seed S`` (its training seed), else ``ARM #K``."""
    run_label: str
    """Its rows' name in run files: ``ARM-trainS`` (``ARM-pK``)."""
    path: Path
    width: int
    options: dict[str, Any] = field(repr=False)
    """The learned controller's options: the policy's weights inline, its budget if it has one."""
    training: dict[str, Any] = field(default_factory=dict)
    """The training's settings (:data:`TRAINING_FIELDS`), as far as its file says."""
    curve: tuple[dict[str, Any], ...] | None = None
    """Its training curve (the rows of ``history``), if any."""
    curve_source: str | None = None


@dataclass(frozen=True)
class PolicyRun(RunSpec):
    """A run of the ``learned`` controller: its options (JSON text: the weights inline, ``mute``) are
    part of its key, so a policy retrained under the same path is run again."""

    policy: str = ""

    def options(self, cache_dir: str | None = None) -> dict[str, Any]:
        return json.loads(self.policy)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "policy": json.loads(self.policy)}


def _training(meta: Mapping[str, Any]) -> dict[str, Any]:
    settings = meta.get("settings") if isinstance(meta.get("settings"), dict) else {}
    objective = meta.get("objective") if isinstance(meta.get("objective"), dict) else {}
    found = {"generations": meta.get("generations"), "population": objective.get("population"),
             "episodes_run": meta.get("episodes_run"), "seed": settings.get("seed"), "width": settings.get("width"),
             **{name: settings.get(name) for name in ("episodes", "intervals", "objective", "energy_budget", "hidden",
                                                       "sigma", "start_noise")}}
    return found


def _curve(path: Path, meta: Mapping[str, Any], where: str) -> tuple[tuple[dict[str, Any], ...] | None, str | None]:
    """The training curve of the policy at ``path``: the history its own file holds (``selfex train``
    writes the same rows to ``training.json``), else the ``training.json`` beside it; (None, None) if neither."""
    beside = path.parent / "training.json"
    if isinstance(meta.get("history"), list):
        history, source = meta["history"], f"{path} (its meta)"
    elif beside.exists():
        try:
            history = json.loads(beside.read_text())["history"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{where}: {str(beside)!r} beside it is not a training.json of selfex train "
                             f"({type(exc).__name__}: {exc}); fix or remove it") from None
        source = str(beside)
    else:
        return None, None
    if not isinstance(history, list) or not all(
            isinstance(row, dict) and {"generation", "best_so_far", "mean_score"} <= set(row) for row in history):
        raise ValueError(f"{where}: the training curve in {source} lacks generation, best_so_far or mean_score")
    return tuple(history), source


def load_arms(settings: Settings) -> list[LoadedPolicy]:
    """Every policy of every arm, read and checked before anything runs.

    Raises:
        ValueError: a policy file missing, unreadable or no policy; a test seed that is one of
            its training seeds; an unreadable ``training.json`` beside it (each named, with its arm).
    """
    loaded = []
    for arm in settings.arms:
        read = []
        for path in arm.policies:
            where = f"--arm {arm.name}: {str(path)!r}"
            try:
                policy, meta = load_policy(path)
            except ValueError as exc:
                raise ValueError(f"--arm {arm.name}: {exc}") from None
            trained_on = meta.get("training_seeds") if isinstance(meta.get("training_seeds"), list) else []
            overlap = sorted(set(settings.seeds) & set(trained_on))
            if overlap:
                raise ValueError(f"--seeds {overlap} are training seeds of {where}: test on starts training never saw")
            curve, source = _curve(path, meta, where)
            read.append((path, policy, meta, curve, source))
        seeds = [_training(meta)["seed"] for _, _, meta, _, _ in read]
        by_seed = all(isinstance(s, int) for s in seeds) and len(set(seeds)) == len(seeds)
        for k, (path, policy, meta, curve, source) in enumerate(read, 1):
            label, run_label = ((f"{arm.name} seed {seeds[k - 1]}", f"{arm.name}-train{seeds[k - 1]}") if by_seed
                                else (f"{arm.name} #{k}", f"{arm.name}-p{k}"))
            loaded.append(LoadedPolicy(arm.name, label, run_label, path, policy.width, policy.to_config(),
                                       _training(meta), curve, source))
    return loaded


def check_oscillator(settings: Settings) -> None:
    """Refuses an oscillator that cannot be loaded, saying how to make the example's importable.

    Raises:
        ValueError: naming ``--oscillator`` and the fix.
    """
    if settings.oscillator is None:
        return
    try:
        resolve_controller(settings.oscillator)
    except UnknownController as exc:
        raise ValueError(
            f"--oscillator {settings.oscillator}: {exc}. The example oscillator is importable with "
            "PYTHONPATH=examples/phase_oscillator (or pip install ./examples/phase_oscillator, then --oscillator "
            "oscillator); --oscillator none leaves its rows out") from None


def fairness(policies: Sequence[LoadedPolicy]) -> dict[str, Any]:
    """Whether every policy was trained alike (:data:`TRAINING_FIELDS`; the width and seed apart), and
    where not, each differing field's values per arm (CMA-ES's own population depends on the number
    of weights, so arms of other widths differ in population and episodes run unless ``--popsize``
    gave them one; the population compared is the one the training used, not the option)."""
    differ: dict[str, dict[str, list[Any]]] = {}
    for name in TRAINING_FIELDS:
        if len({json.dumps(p.training.get(name)) for p in policies}) > 1:
            differ[name] = {arm: sorted({p.training.get(name) for p in policies if p.arm == arm}, key=str)
                            for arm in dict.fromkeys(p.arm for p in policies)}
    return {"same_training": not differ, "differs_in": differ}


# --- the plan -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Group:
    """One row's runs: a label (a policy's run label, ``LABEL-muted``, or a comparator's), a length, a horizon."""

    row: str
    n_units: int
    intervals: int


def plan(physics: CreatureConfig, selfex: SelfExConfig, settings: Settings, policies: Sequence[LoadedPolicy],
         pre_keys: Mapping[tuple[str, int], str], code: str) -> dict[Group, list[RunSpec]]:
    """Every row's runs in seed order; ``pre_keys``: SelfEx's pre-experiment key per (row, cubes).

    A row that two sections share (a policy at the creature's length, in the comparison and in
    the lengths) is one group, run once.
    """
    n0, T = physics.n_units, settings.intervals
    groups: dict[Group, list[RunSpec]] = {}
    tcp_code = code_digest(TCP_CODE_PATHS) if "fault" in settings.robustness else ""  # the fault's runs' code

    def add(row: str, controller: str, n: int, intervals: int, *, row_selfex: SelfExConfig | None = None,
            forces: Any = None, policy: Mapping[str, Any] | None = None, condition: str | None = None) -> None:
        group = Group(row, n, intervals)
        if group in groups:
            return
        length = TABLE if intervals == T else LONG
        at = replace(physics, n_units=n, max_intervals=intervals)
        faults: tuple[str, ...] = ()
        if condition is not None:
            at = settings.condition_physics(at, condition)
            faults = (settings.fault(),) if condition == "fault" else ()
        key = pre_keys[(row, n)] if row_selfex is not None else None
        common = dict(label=f"{row}-n{n}", controller=controller, intervals=intervals, length=length, physics=at,
                      selfex=row_selfex, pre_experiment_key=key, code=tcp_code if faults else code, forces=forces,
                      controller_code=controller_code(controller), faults=faults)
        groups[group] = [PolicyRun(seed=seed, policy=json.dumps(dict(policy), sort_keys=True), **common)
                         if policy is not None else RunSpec(seed=seed, **common) for seed in settings.seeds]

    for p in policies:
        add(p.run_label, "learned", n0, T, policy=p.options)
    for p in policies:
        if p.width:
            add(f"{p.run_label}-muted", "learned", n0, T, policy={**p.options, "mute": True})
    add(SELFEX, "selfex", n0, T, row_selfex=selfex)
    if settings.best is not None:
        add(BEST, "selfex", n0, T, row_selfex=settings.best)
    if settings.mix is not None:
        add(MIX, "open-loop", n0, T,
            forces=tuple(tuple(tuple(float(f) for f in phase) for phase in unit) for unit in settings.mix))
    for name in PATTERN_NAMES:
        add(name, name, n0, T)
    if settings.oscillator is not None:
        add(OSC, settings.oscillator, n0, T)
    for p in policies:
        add(p.run_label, "learned", n0, settings.budget_intervals, policy=p.options)
    for n in settings.lengths:
        for p in policies:
            add(p.run_label, "learned", n, T, policy=p.options)
        add(SELFEX, "selfex", n, T, row_selfex=selfex)
        if settings.oscillator is not None:
            add(OSC, settings.oscillator, n, T)
    for condition in settings.robustness:
        for p in policies:
            add(condition_row(p.run_label, condition), "learned", n0, T, policy=p.options, condition=condition)
        add(condition_row(SELFEX, condition), "selfex", n0, T, row_selfex=selfex, condition=condition)
    return groups


def condition_row(row: str, condition: str) -> str:
    """The run label of ``row`` under a robustness condition: ``ROW-CONDITION``."""
    return f"{row}-{condition}"


def pre_experiments(physics: CreatureConfig, selfex: SelfExConfig, settings: Settings) -> dict[tuple[str, int], str]:
    """SelfEx's pre-experiment key per (row, cubes), each run (or found cached) here, once."""
    keys = {(SELFEX, n): run_pre_experiment(replace(physics, n_units=n), selfex, cache_dir=settings.cache_dir).key
            for n in dict.fromkeys((physics.n_units, *settings.lengths))}
    if settings.best is not None:
        keys[(BEST, physics.n_units)] = run_pre_experiment(physics, settings.best, cache_dir=settings.cache_dir).key
    for condition in settings.robustness:  # the small arena's is its own (the perturbations are not in its key)
        keys[(condition_row(SELFEX, condition), physics.n_units)] = run_pre_experiment(
            settings.condition_physics(physics, condition), selfex, cache_dir=settings.cache_dir).key
    return keys


def run_values(record: Mapping[str, Any], edge: float, walls: bool = False) -> dict[str, Any]:
    """A run file's measures: EnC_tot, avgΔS and net travel per interval (cube edges; None where undefined);
    a run with faults, the agents killed (``killed``); ``walls``: the share of its intervals at a wall
    (``at_wall``, :func:`~selfex_marl.experiments.common.obstacles.at_wall_share`)."""
    result = record["result"]

    def number(value: Any, scale: float = 1.0) -> float | None:
        return None if value is None or not math.isfinite(float(value)) else float(value) / scale

    killed = [event["agent"] for event in result.get("faults", []) if event.get("kind") == "kill"]
    return {"seed": record["spec"]["seed"], "energy": number(result["energy"]),
            "avg_delta_s": number(result["avg_delta_s"], edge), "net_travel": number(result["net_travel"]),
            "intervals": result["intervals"], "failed": bool(result["failure"] or result["physics_error"]),
            **({"killed": killed} if record["spec"].get("faults") else {}),
            **({"at_wall": at_wall_share(record, edge)} if walls else {})}


def measure(executor: Executor, groups: Mapping[Group, list[RunSpec]], runs_dir: Path,
            cache_dir: Path | None) -> tuple[dict[Group, list[dict[str, Any]]], int, int]:
    """Runs what is not on disk yet (a progress bar on stderr); returns each group's records in seed
    order, and how many runs were reused and computed.

    Raises:
        RuntimeError: a run failed to run (the others are saved).
        KeyboardInterrupt: after stopping the executor; every run finished before is on disk.
    """
    records, todo = split_cached((spec for specs in groups.values() for spec in specs), runs_dir)
    total = sum(len(specs) for specs in groups.values())
    reused = len(records)
    LOG.info("compare-learned: %d runs: %d reused from %s, %d to compute on %s", total, reused, runs_dir, len(todo),
             executor.describe())
    computed, errors = run_all(todo, executor, cache_dir, reused, total, "compare-learned")
    if errors:
        raise RuntimeError(f"{len(errors)} run(s) failed, first: {errors[0]}")
    records.update(computed)
    return ({group: [records[spec.file_name] for spec in specs] for group, specs in groups.items()}, reused,
            len(computed))


# --- the summaries ---------------------------------------------------------------------------------------------


def _column(runs: Sequence[Mapping[str, Any]], name: str) -> np.ndarray:
    return np.array([math.nan if r[name] is None else r[name] for r in runs], dtype=np.float64)


def _complete(*tables: np.ndarray) -> tuple[list[np.ndarray], int]:
    """The tables (rows x the same starts) on the starts where every value of every table is finite."""
    keep = np.all([np.isfinite(t).all(axis=0) for t in tables], axis=0)
    return [t[:, keep] for t in tables], int(keep.sum())


def _interval(estimate: Any, starts: int) -> dict[str, Any]:
    return {**estimate.as_dict(), "starts": starts}


def one_row(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """A policy's or a comparator's measures: the mean over its starts and its bootstrap interval."""
    out: dict[str, Any] = {"runs": len(runs), "failed": sum(bool(r["failed"]) for r in runs)}
    for m in MEASURES:
        values = _column(runs, m)
        values = values[np.isfinite(values)]
        out[m] = _interval(mean_interval(values), len(values)) if len(values) else None
        out[f"{m}_max"] = float(values.max()) if len(values) else None
    return out


def arm_row(rows: Sequence[Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """An arm's measures from its policies' runs (the same starts each): the mean over the policies of
    each one's mean over the starts, with the interval of the policies and starts resampled apart,
    each policy's mean, and their standard deviation (ddof = 1: the spread over the training seeds)."""
    out: dict[str, Any] = {"policies": len(rows)}
    for m in MEASURES:
        (table,), starts = _complete(np.stack([_column(runs, m) for runs in rows]))
        if not starts:
            out[m] = None
            continue
        means = table.mean(axis=1)
        out[m] = {**_interval(crossed_interval(table), starts), "policy_means": means.tolist(),
                  "sd": float(np.std(means, ddof=1)) if len(means) > 1 else None}
    return out


def crossed_difference(a: Sequence[Sequence[Mapping[str, Any]]], b: Sequence[Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """mean(a) − mean(b) per measure, each a group of policies' (or one comparator's) runs on the same starts:
    the policies of each resampled on their own, the starts once for both (paired)."""
    out = {}
    for m in MEASURES:
        (ta, tb), starts = _complete(np.stack([_column(r, m) for r in a]), np.stack([_column(r, m) for r in b]))
        out[m] = _interval(crossed_difference_interval(ta, tb), starts) if starts else None
    return out


def paired(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """mean(a − b) per measure over the starts both finished, the per-start differences resampled."""
    out = {}
    for m in MEASURES:
        (ta, tb), starts = _complete(_column(a, m)[None, :], _column(b, m)[None, :])
        out[m] = _interval(paired_difference_interval(ta[0], tb[0]), starts) if starts else None
    return out


def muted_difference(rows: Sequence[Sequence[Mapping[str, Any]]],
                     muted: Sequence[Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """An arm minus itself muted (or under a robustness condition minus itself undisturbed): each policy's
    per-start differences, policies and starts resampled apart."""
    out = {}
    for m in MEASURES:
        talking = np.stack([_column(r, m) for r in rows])
        silent = np.stack([_column(r, m) for r in muted])
        (difference,), starts = _complete(talking - silent)
        out[m] = _interval(crossed_interval(difference), starts) if starts else None
    return out


def summarise(runs: Mapping[Group, Sequence[Mapping[str, Any]]], policies: Sequence[LoadedPolicy],
              settings: Settings, n_units: int, arena: float | None = None) -> dict[str, Any]:
    """Every summary of ``comparison.json`` from the runs' measures (:func:`run_values`) per group:
    the ablation (item 3), the comparison (item 4), the budget (item 1), the lengths (item 5) and the
    robustness (item 6; ``arena``: the walls condition's side, cube edges, as recorded)."""
    T = settings.intervals
    arms = list(dict.fromkeys(p.arm for p in policies))
    of_arm = {arm: [p for p in policies if p.arm == arm] for arm in arms}

    def at(row: str, n: int = n_units, intervals: int = T) -> Sequence[Mapping[str, Any]]:
        return runs[Group(row, n, intervals)]

    def arm_runs(arm: str, n: int = n_units, intervals: int = T, suffix: str = "") -> list:
        return [at(p.run_label + suffix, n, intervals) for p in of_arm[arm]]

    comparators = [row for row in (SELFEX, BEST, MIX, *PATTERN_NAMES, OSC) if Group(row, n_units, T) in runs]
    talking = [arm for arm in arms if all(p.width for p in of_arm[arm])]

    ablation = {
        "policies": {p.label: {"arm": p.arm, **one_row(at(p.run_label))} for p in policies},
        "muted": {p.label: {"arm": p.arm, **one_row(at(p.run_label + "-muted"))} for p in policies if p.width},
        "arms": {arm: arm_row(arm_runs(arm)) for arm in arms},
        "arms_muted": {arm: arm_row(arm_runs(arm, suffix="-muted")) for arm in talking},
        "differences": [{"a": a, "b": b, **crossed_difference(arm_runs(a), arm_runs(b))}
                        for i, a in enumerate(arms) for b in arms[i + 1:]],
        "minus_muted": {
            "policies": {p.label: paired(at(p.run_label), at(p.run_label + "-muted")) for p in policies if p.width},
            "arms": {arm: muted_difference(arm_runs(arm), arm_runs(arm, suffix="-muted")) for arm in talking}},
    }
    comparison = {
        "comparators": {row: {"title": TITLES[row], **one_row(at(row))} for row in comparators},
        "arm_minus": {arm: {row: crossed_difference(arm_runs(arm), [at(row)]) for row in comparators} for arm in arms},
        "policy_minus": {p.label: {row: paired(at(p.run_label), at(row)) for row in comparators} for p in policies},
    }
    limit = settings.energy_limit * n_units
    budget = {"limit": limit, "horizons": {}}
    for intervals in dict.fromkeys((T, settings.budget_intervals)):
        rows = {p.label: one_row(at(p.run_label, intervals=intervals)) for p in policies}
        for row in rows.values():
            row["holds"] = row["energy_max"] is not None and row["energy_max"] <= limit and row["failed"] == 0
        budget["horizons"][str(intervals)] = {
            "policies": rows, "arms": {arm: arm_row(arm_runs(arm, intervals=intervals)) for arm in arms},
            "holds": all(row["holds"] for row in rows.values())}
    lengths = {}
    for n in settings.lengths:
        rows = {p.label: one_row(at(p.run_label, n)) for p in policies}
        rows.update({TITLES[row]: one_row(at(row, n)) for row in (SELFEX, OSC) if Group(row, n, T) in runs})
        lengths[str(n)] = {"arms": {arm: arm_row(arm_runs(arm, n)) for arm in arms}, "rows": rows}
    robustness = {condition: robust(runs, policies, settings, n_units, condition, arena)
                  for condition in settings.robustness}
    return {"ablation": ablation, "comparison": comparison, "budget": budget, "lengths": lengths,
            "robustness": robustness}


def _share(rows: Sequence[Sequence[Mapping[str, Any]]]) -> dict[str, Any] | None:
    """The mean share of intervals at a wall over one row's starts (one row: its interval over the starts)
    or over an arm's policies' (several: policies and starts resampled apart); None where no run has one."""
    (table,), starts = _complete(np.stack([_column(r, "at_wall") for r in rows]))
    if not starts:
        return None
    return _interval(mean_interval(table[0]) if len(rows) == 1 else crossed_interval(table), starts)


def robust(runs: Mapping[Group, Sequence[Mapping[str, Any]]], policies: Sequence[LoadedPolicy], settings: Settings,
           n_units: int, condition: str, arena: float | None = None) -> dict[str, Any]:
    """One robustness condition's summary: each policy, each arm and SelfEx under it (:func:`one_row`,
    :func:`arm_row`), each minus itself undisturbed on the same starts (``minus_undisturbed``: a row's
    per-start differences resampled, :func:`paired`; an arm's per-policy, per-start differences, policies
    and starts resampled apart); the walls' share of intervals at a wall (``at_wall``) and its arena's side
    (``arena``, cube edges); the fault's runs in which it happened (``faulted``)."""
    T = settings.intervals

    def at(row: str) -> Sequence[Mapping[str, Any]]:
        return runs[Group(row, n_units, T)]

    def row_of(row: str) -> dict[str, Any]:
        under = at(condition_row(row, condition))
        out = {**one_row(under), "minus_undisturbed": paired(under, at(row))}
        if condition == "walls":
            out["at_wall"] = _share([under])
        if condition == "fault":
            out["faulted"] = sum(bool(r.get("killed")) for r in under)
        return out

    arms = list(dict.fromkeys(p.arm for p in policies))
    arm_rows = {}
    for arm in arms:
        own = [p.run_label for p in policies if p.arm == arm]
        under = [at(condition_row(label, condition)) for label in own]
        arm_rows[arm] = {**arm_row(under), "minus_undisturbed": muted_difference(under, [at(label) for label in own]),
                         **({"at_wall": _share(under)} if condition == "walls" else {})}
    what = {"fault": {"fault": settings.fault(), "transport": "tcp"},
            "perturbed": {"perturbation_probability": settings.perturbation_probability,
                          "perturbation_strength": settings.perturbation_strength},
            "walls": {"arena_size": arena}}[condition]
    return {"title": CONDITIONS[condition], **what, "arms": arm_rows,
            "policies": {p.label: {"arm": p.arm, **row_of(p.run_label)} for p in policies},
            "selfex": {"title": TITLES[SELFEX], **row_of(SELFEX)}}


# --- the report ------------------------------------------------------------------------------------------------


def _cell(values: Mapping[str, Any] | None, digits: int, signed: bool = False, scale: float = 1.0) -> str:
    """``mean [low, high]`` (the mean alone where the interval is a point; — for none)."""
    if values is None:
        return "—"
    sign = "+" if signed else ""
    # a value that rounds to 0 shows as 0, not -0
    mean, low, high = (0.0 if abs(v) < 0.5 * 10 ** -digits else v
                       for v in (scale * values[part] for part in ("mean", "low", "high")))
    if round(low, digits) == round(high, digits):
        return f"{mean:{sign}.{digits}f}"
    return f"{mean:{sign}.{digits}f} [{low:{sign}.{digits}f}, {high:{sign}.{digits}f}]"


def _cells(row: Mapping[str, Any], signed: bool = False) -> str:
    return " | ".join(_cell(row.get(m), DIGITS[m], signed) for m in MEASURES)


def _spread(arm: Mapping[str, Any], m: str) -> str:
    values = arm.get(m)
    if values is None:
        return "—"
    means = ", ".join(f"{v:.{DIGITS[m]}f}" for v in values["policy_means"])
    return f"{means}" + ("" if values["sd"] is None else f" (sd {values['sd']:.{DIGITS[m]}f})")


def format_markdown(summary: Mapping[str, Any], policies: Sequence[LoadedPolicy], settings: Settings,
                    n_units: int, header: Sequence[str], fair: Mapping[str, Any]) -> str:
    """``comparison.md``: the policies, then items 3, 4, 1, 5 and 6, each table saying what its cells are."""
    T, S = settings.intervals, len(settings.seeds)
    measures = "| EnC_tot | avgΔS | net travel |"
    rule = "---:|---:|---:|"
    ablation, comparison = summary["ablation"], summary["comparison"]
    lines = [
        "# The learned controller, compared on the same starts", "",
        f"Every controller runs from the same {S} test starts (seeds {_seed_text(settings.seeds)}, each its own "
        "jittered start), none of them a training seed. Per interval: EnC_tot (energy summed over the cubes), "
        "avgΔS (cube edges, wiggling included) and net travel (the centre's start-to-end distance, cube edges: "
        "progress only). Every interval is 95 %, a percentile bootstrap of 10 000 resamples: a policy's or a "
        "comparator's over its starts; an arm's over its policies (training seeds) and the starts, resampled "
        "apart, around the mean of its policies' means; a difference is paired by start (the section says how).",
        "", *header, "",
        "## The policies", "",
        "| arm | policy | file | width | hidden | budget | generations | population | episodes × intervals "
        "| episodes run | curve |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for p in policies:
        t = p.training
        shown = {name: "—" if t.get(name) is None else t[name] for name in t}
        lines.append(f"| {p.arm} | {p.label} | `{p.path}` | {p.width} | {shown['hidden']} | "
                     f"{p.options.get('budget', 'none')} | {shown['generations']} | {shown['population']} | "
                     f"{shown['episodes']} × {shown['intervals']} | {shown['episodes_run']} | "
                     f"{p.curve_source or '—'} |")
    if fair["same_training"]:
        lines += ["", "Every policy was trained alike (" + ", ".join(TRAINING_FIELDS) + "), the width and the seed apart."]
    else:
        differs = "; ".join(f"{name}: " + ", ".join(f"{arm} {'/'.join(map(str, values))}" for arm, values in by_arm.items())
                            for name, by_arm in fair["differs_in"].items())
        lines += ["", f"**The trainings differ** (besides the width and the seed) in {differs}."]
    lines += ["",
              f"## What talking is worth ({n_units} cubes, {T} intervals)", "",
              "Each policy: the mean over the starts [its interval]. Each arm: the mean of its policies' means "
              "[policies and starts resampled]; its spread: each policy's mean (and their standard deviation).", "",
              f"| arm | policy {measures} net travel of each policy |", f"|---|---|{rule}---|"]
    for arm, row in ablation["arms"].items():
        for p in (p for p in policies if p.arm == arm):
            lines.append(f"| {arm} | {p.label} | {_cells(ablation['policies'][p.label])} | |")
            if p.label in ablation["muted"]:
                lines.append(f"| {arm} | {p.label}, messages zeroed | {_cells(ablation['muted'][p.label])} | |")
        lines.append(f"| **{arm}** | mean of {row['policies']} | {_cells(row)} | {_spread(row, 'net_travel')} |")
        if arm in ablation["arms_muted"]:
            muted = ablation["arms_muted"][arm]
            lines.append(f"| **{arm}**, messages zeroed | mean of {muted['policies']} | {_cells(muted)} "
                         f"| {_spread(muted, 'net_travel')} |")
    lines += ["", "The differences: arm − arm, each arm's policies resampled on their own and the starts drawn once "
              "for both (paired by start); a policy − itself muted, the per-start differences resampled; an arm − "
              "itself muted, each policy's per-start differences, policies and starts resampled apart.", "",
              f"| difference {measures}", f"|---|{rule}"]
    for d in ablation["differences"]:
        lines.append(f"| {d['a']} − {d['b']} | {_cells(d, True)} |")
    for arm, d in ablation["minus_muted"]["arms"].items():
        lines.append(f"| {arm} − {arm} muted | {_cells(d, True)} |")
    for label, d in ablation["minus_muted"]["policies"].items():
        lines.append(f"| {label} − itself muted | {_cells(d, True)} |")
    lines += ["", f"## Against every other controller ({n_units} cubes, {T} intervals)", "",
              f"| controller {measures} EnC_tot / cube |", f"|---|{rule}---:|"]
    for arm, row in ablation["arms"].items():
        lines.append(f"| **{arm}** (mean of {row['policies']}) | {_cells(row)} | {_per_cube(row, n_units)} |")
    for p in policies:
        row = ablation["policies"][p.label]
        lines.append(f"| {p.label} | {_cells(row)} | {_per_cube(row, n_units)} |")
    for row in comparison["comparators"].values():
        lines.append(f"| {row['title']} | {_cells(row)} | {_per_cube(row, n_units)} |")
    lines += ["", "Paired differences, learned − comparator, on the same starts: an arm's policies and the starts "
              "resampled (the starts drawn once for both); a policy's per-start differences resampled.", ""]
    for arm, against in comparison["arm_minus"].items():
        lines += [f"### {arm} − each comparator", "", "| comparator | Δ EnC_tot | Δ avgΔS | Δ net travel |",
                  f"|---|{rule}"]
        lines += [f"| {TITLES[row]} | {_cells(d, True)} |" for row, d in against.items()]
        lines.append("")
    labels = list(comparison["policy_minus"])
    lines += ["### Each policy − each comparator: Δ net travel", "",
              "| comparator | " + " | ".join(labels) + " |", "|---|" + "---:|" * len(labels)]
    for row in comparison["comparators"]:
        lines.append(f"| {TITLES[row]} | " + " | ".join(
            _cell(comparison["policy_minus"][label][row]["net_travel"], 3, True) for label in labels) + " |")
    budget = summary["budget"]
    lines += ["", f"## The energy budget ({n_units} cubes)", "",
              f"EnC_tot of every policy from the same starts, on each horizon: the mean [its interval over the "
              f"starts], the largest run's, and whether every run stayed at or under {budget['limit']:.2f} "
              f"({settings.energy_limit:g} per cube).", "",
              "| intervals | policy | EnC_tot | EnC_tot / cube | largest run | every run ≤ limit |",
              "|---:|---|---:|---:|---:|---|"]
    for intervals, horizon in budget["horizons"].items():
        for arm, row in horizon["arms"].items():
            lines.append(f"| {intervals} | **{arm}** (mean of {row['policies']}) | {_cell(row['energy'], 2)} | "
                         f"{_per_cube(row, n_units)} | | |")
        for label, row in horizon["policies"].items():
            largest = "—" if row["energy_max"] is None else f"{row['energy_max']:.2f}"
            lines.append(f"| {intervals} | {label} | {_cell(row['energy'], 2)} | {_per_cube(row, n_units)} | "
                         f"{largest} | {'yes' if row['holds'] else '**no**'} |")
    if summary["lengths"]:
        lines += ["", f"## One policy for any length ({T} intervals)", "",
                  "Each policy as trained (not retrained), beside SelfEx and the oscillator at each length.", "",
                  f"| cubes | controller {measures} EnC_tot / cube |", f"|---:|---|{rule}---:|"]
        for n, section in summary["lengths"].items():
            for arm, row in section["arms"].items():
                lines.append(f"| {n} | **{arm}** (mean of {row['policies']}) | {_cells(row)} | "
                             f"{_per_cube(row, int(n))} |")
            for label, row in section["rows"].items():
                lines.append(f"| {n} | {label} | {_cells(row)} | {_per_cube(row, int(n))} |")
    if summary["robustness"]:
        lines += robustness_lines(summary["robustness"], policies, n_units, T)
    return "\n".join(lines) + "\n"


def robustness_lines(robustness: Mapping[str, Any], policies: Sequence[LoadedPolicy], n_units: int,
                     T: int) -> list[str]:
    """``comparison.md``'s Robustness section: per condition, each arm, policy and SelfEx under it and
    minus itself undisturbed."""
    lines = ["", f"## Robustness ({n_units} cubes, {T} intervals)", "",
             "Every policy and SelfEx from the same starts under each condition, beside its own undisturbed run "
             "(the tables above): the mean [its interval] under the condition, and Δ, the condition's run minus "
             "the undisturbed one on the same start (a row's per-start differences resampled; an arm's per-policy, "
             "per-start differences, its policies and the starts resampled apart). How far it keeps moving: the "
             "net travel, and its Δ."]
    heads = {"fault": lambda c: f"### A lost neighbour: {c['fault']} over tcp",
             "perturbed": lambda c: f"### Perturbations on: probability {c['perturbation_probability']:g} per "
                                    f"clock phase, strength {c['perturbation_strength']:g}",
             "walls": lambda c: f"### The small arena: {c['arena_size']:g} edges a side"}
    notes = {"fault": "The fault kills the unit's process at the start of that interval (as `selfex run --transport "
                      "tcp --inject-fault` does): from then on it is passive (zero force), its neighbours drop it; "
                      "the run goes on. *Faulted*: the runs in which the kill happened.",
             "perturbed": "An angular impulse on one random unit, at that chance per clock phase.",
             "walls": "The walls study's small arena (`selfex walls`). *At wall*: the share of the intervals at a "
                      "wall (a unit touching it or within one edge, as `selfex walls` counts it)."}
    for condition, c in robustness.items():
        extra = {"fault": " faulted |", "walls": " at wall, % |"}.get(condition, "")
        lines += ["", heads[condition](c), "", notes[condition], "",
                  f"| controller | EnC_tot | avgΔS | net travel | Δ EnC_tot | Δ avgΔS | Δ net travel |{extra}",
                  "|---|" + "---:|" * (6 + bool(extra))]

        def tail(row: Mapping[str, Any]) -> str:
            if condition == "fault":
                return f" {row['faulted']}/{row['runs']} |" if "faulted" in row else " |"
            if condition == "walls":
                return f" {_cell(row.get('at_wall'), 0, scale=100)} |"
            return ""

        for arm, row in c["arms"].items():
            lines.append(f"| **{arm}** (mean of {row['policies']}) | {_cells(row)} | "
                         f"{_cells(row['minus_undisturbed'], True)} |{tail(row)}")
        for p in policies:
            row = c["policies"][p.label]
            lines.append(f"| {p.label} | {_cells(row)} | {_cells(row['minus_undisturbed'], True)} |{tail(row)}")
        row = c["selfex"]
        lines.append(f"| {row['title']} | {_cells(row)} | {_cells(row['minus_undisturbed'], True)} |{tail(row)}")
    return lines


def robustness_text(settings: Settings, arena: float | None) -> str:
    """The robustness conditions run, in words (``comparison.md``'s header)."""
    words = {"fault": f"a lost neighbour ({settings.fault()}, over tcp)",
             "perturbed": f"perturbations on (probability {settings.perturbation_probability:g} per phase, "
                          f"strength {settings.perturbation_strength:g})",
             "walls": f"the small arena ({arena:g} edges)" if arena is not None else ""}
    return "; ".join(words[c] for c in settings.robustness) or "not run (--robustness none)"


def _per_cube(row: Mapping[str, Any], n: int) -> str:
    return _cell(row.get("energy"), 2, scale=1 / n)


def _seed_text(seeds: Sequence[int]) -> str:
    ordered = list(seeds)
    if ordered == list(range(ordered[0], ordered[0] + len(ordered))) and len(ordered) > 2:
        return f"{ordered[0]}-{ordered[-1]}"
    return ", ".join(map(str, ordered))


def curve_figure(policies: Sequence[LoadedPolicy], path: Path) -> bool:
    """Every policy's training curve (best score so far, solid; the generation's mean, dotted), one colour per
    arm, as a PNG; False (nothing written) when no policy has a curve."""
    drawn = [p for p in policies if p.curve]
    if not drawn:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = dict(zip(dict.fromkeys(p.arm for p in policies), plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    figure, axis = plt.subplots(figsize=(7.0, 4.2))
    for p in drawn:
        gens = [row["generation"] for row in p.curve]
        colour = colours.get(p.arm, "black")
        k = [q for q in drawn if q.arm == p.arm].index(p)  # the arm's k-th seed: its own dashes
        style = ("-", "--", "-.", (0, (5, 1, 1, 1)))[k % 4]
        axis.plot(gens, [row["best_so_far"] for row in p.curve], color=colour, ls=style, label=f"{p.label}: best so far")
        axis.plot(gens, [row["mean_score"] for row in p.curve], color=colour, ls=":", alpha=0.5, lw=0.8)
    axis.set_xlabel("generation")
    axis.set_ylabel("score (net travel - energy penalty)")
    axis.set_title("training curves (dotted: each generation's mean)", fontsize=9)
    axis.legend(fontsize=7)
    axis.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return True


def check_inputs(physics: CreatureConfig, settings: Settings) -> list[LoadedPolicy]:
    """Every input read and checked, nothing run: the policies (:func:`load_arms`), the oscillator
    (:func:`check_oscillator`), the fixed mix's creature, the robustness settings against the creature
    (:meth:`Settings.check_creature`); returns the policies.

    Raises:
        ValueError: naming the option and what is wrong.
    """
    policies = load_arms(settings)
    check_oscillator(settings)
    settings.check_creature(physics)
    if settings.mix is not None and np.asarray(settings.mix).shape != (physics.n_units, 2, 3):
        raise ValueError(f"--fixed-mix: its forces are for {np.asarray(settings.mix).shape[0]} cubes, this creature "
                         f"has {physics.n_units}")
    return policies


def compare(out: Path, physics: CreatureConfig, selfex: SelfExConfig, settings: Settings, executor: Executor,
            *, allow_version_mix: bool = False) -> dict[str, Any]:
    """Reads every policy (refusing a bad one before anything runs), runs (or reuses) every run under
    ``out/runs`` and writes ``comparison.json``, ``comparison.md`` and ``training.png``; returns what
    ``comparison.json`` holds, less its provenance.

    Raises:
        ValueError: a policy file missing or unreadable, a test seed a training seed, an oscillator
            that cannot be loaded, a fixed mix of another creature (before any run).
        BlockingIOError: another comparison holds ``out``'s lock.
        VersionMismatch: ``out`` was made with other versions (unless ``allow_version_mix``).
        RuntimeError: a run failed to run (the others are saved).
        KeyboardInterrupt: after stopping the executor; every run finished before is on disk.
    """
    started = time.perf_counter()
    physics = settings.on(physics)
    policies = check_inputs(physics, settings)
    for name in ("comparison.json", "comparison.md", "training.png"):
        ensure_writable(out / name, "--out")
    runs_dir = prepare_out(out, allow_version_mix)
    with exclusive_lock(out / LOCK_FILE, f"--out {str(out)!r}"):
        remove_stale(runs_dir)
        groups = plan(physics, selfex, settings, policies, pre_experiments(physics, selfex, settings),
                      code_digest(CODE_PATHS))
        with executor:
            where = executor.describe()
            records, reused, computed = measure(executor, groups, runs_dir, settings.cache_dir)
        walls_rows = {condition_row(row, "walls") for row in (SELFEX, *(p.run_label for p in policies))}
        values = {group: [run_values(r, physics.cube_edge, group.row in walls_rows) | {"file": spec.file_name}
                          for r, spec in zip(records[group], groups[group])] for group in groups}
        arena = (settings.condition_physics(physics, "walls").arena_side / physics.cube_edge
                 if "walls" in settings.robustness else None)
        summary = summarise(values, policies, settings, physics.n_units, arena)
        fair = fairness(policies)
        described = {"test starts": f"seeds {_seed_text(settings.seeds)}, jittered (reset_noise_scale "
                                    f"{physics.reset_noise_scale:g})",
                     "intervals": f"{settings.intervals} per run; the budget's check {settings.budget_intervals}",
                     "lengths": ", ".join(map(str, settings.lengths)) or "none",
                     "SelfExConfig": ", ".join(f"`{k}={v}`" for k, v in asdict(selfex).items()
                                               if v != getattr(SelfExConfig(), k)) or "the paper's constants",
                     "oscillator": settings.oscillator or "not run (--oscillator none)",
                     "robustness": robustness_text(settings, arena),
                     "runs": f"{sum(len(s) for s in groups.values())} ({computed} computed, {reused} reused), on {where}"}
        curves = curve_figure(policies, out / "training.png")
        result = {
            "settings": settings.stored(), "selfex": asdict(selfex),
            "physics": asdict(replace(physics, max_intervals=settings.intervals)),
            "policies": [{"arm": p.arm, "label": p.label, "file": str(p.path), "width": p.width,
                          "budget": p.options.get("budget"), "training": p.training, "curve": p.curve_source,
                          "run_label": p.run_label} for p in policies],
            "fairness": fair, **summary,
            "runs": [{"row": g.row, "n_units": g.n_units, "intervals": g.intervals, "runs": v}
                     for g, v in values.items()],
            "training_png": curves, "executor": where, "runs_reused": reused, "runs_computed": computed,
            "wall_seconds": round(time.perf_counter() - started, 1),
        }
        write_text(out / "comparison.md", format_markdown(summary, policies, settings, physics.n_units,
                                                          header_lines(physics, described), fair))
        write_result(out / "comparison.json", result, physics, selfex, settings.stored())
        return result
