"""The pre-experimental phase: seeds every lymphnode from the five patterns (SPEC §3).

"each of the movement patterns described earlier are tested for a variable length of
time (in terms of multiples of T_eval) to determine utility values. During this phase,
external perturbations are applied randomly to the creature in order to obtain a large
interval of rotations as condition field of the antibodies."

Each pattern runs for ``intervals_per_pattern`` intervals with random perturbations on;
for every unit and interval we record the orientation at the start, the unit's action,
its ΔS and its energy, and :func:`~selfex_marl.agents.seeding.seed_repertoire` picks
``antibodies_per_pattern`` records per pattern spread over orientations.

The result depends only on the physics, these settings, the seed and the code, so it is
cached on disk under a key made of all four (``selfex pre-experiment`` says where).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from selfex_marl.agents import repertoire_store
from selfex_marl.agents.antibody import Repertoire
from selfex_marl.agents.config import SelfExConfig
from selfex_marl.agents.seeding import PatternRecords, seed_repertoire
from selfex_marl.config import CreatureConfig, check_fields
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime.io import code_digest, write_bytes
from selfex_marl.observation import ORIENTATION
from selfex_marl.patterns import PATTERN_NAMES, pattern_actions

CACHE_ENV = "SELFEX_CACHE_DIR"
CODE_PATHS = (
    "config.py", "patterns.py", "observation.py", "envs", "agents/antibody.py", "agents/seeding.py",
    "agents/equations.py", "agents/repertoire_store.py", "experiments/pre_experiment.py",
)
"""The sources the repertoires come from: their digest is part of the cache key."""


@dataclass(frozen=True)
class PreExperimentConfig:
    """How the pre-experimental phase runs."""

    intervals_per_pattern: int = 30
    """Intervals each pattern runs for (choice: the paper says 'a variable length')."""
    perturbation_probability: float = 0.5
    """Chance per clock phase of an angular impulse on one random unit."""
    perturbation_strength: float = 3.0
    """Magnitude of each impulse (N·m·s)."""
    seed: int = 0
    """Seeds the perturbations and the choice of records."""

    def __post_init__(self) -> None:
        check_fields(self, {
            "intervals_per_pattern": ("int", 1, None),
            "perturbation_probability": ("float", 0.0, 1.0),
            "perturbation_strength": ("float", 0.0, None),
            "seed": ("int", 0, None),
        })


@dataclass(frozen=True)
class PreExperimentResult:
    """One repertoire per unit, and where it was cached."""

    repertoires: tuple[Repertoire, ...]
    cache_path: Path
    from_cache: bool
    key: str
    """The cache key (:func:`cache_key`): what the repertoires depend on."""


def default_cache_dir() -> Path:
    """``$SELFEX_CACHE_DIR``, else ``~/.cache/selfex-marl``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "selfex-marl")


def cache_key(physics: CreatureConfig, settings: PreExperimentConfig, selfex: SelfExConfig) -> str:
    """A digest of everything the repertoires depend on: physics (not the episode length or
    the episode's perturbations), these settings, and the code that makes them."""
    physics_fields = asdict(physics)
    for name in ("max_intervals", "perturbation_probability", "perturbation_strength"):
        physics_fields.pop(name)
    blob = json.dumps({
        "physics": physics_fields, "settings": asdict(settings),
        "antibodies_per_pattern": selfex.antibodies_per_pattern, "code": code_digest(CODE_PATHS),
    }, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def record_patterns(physics: CreatureConfig, settings: PreExperimentConfig) -> list[list[PatternRecords]]:
    """Runs every pattern with perturbations; returns, per unit, one record set per pattern."""
    n = physics.n_units
    config = replace(physics, max_intervals=settings.intervals_per_pattern,
                     perturbation_probability=settings.perturbation_probability,
                     perturbation_strength=settings.perturbation_strength)
    per_unit: list[list[PatternRecords]] = [[] for _ in range(n)]
    seeds = np.random.SeedSequence(settings.seed).generate_state(len(PATTERN_NAMES))
    for pattern_id, name in enumerate(PATTERN_NAMES):
        forces = pattern_actions(name, n)
        env = CreatureEnv(config)
        observations, _ = env.reset(seed=int(seeds[pattern_id]))
        starts, distances, energies = [], [], []
        step = 0
        while env.agents:
            if step % 2 == 0:
                starts.append(np.stack([observations[a][ORIENTATION] for a in env.possible_agents]))
            observations, _, _, _, infos = env.step({a: forces[i, step % 2] for i, a in enumerate(env.agents)})
            step += 1
            if any("physics_error" in info for info in infos.values()):
                starts.pop()
                break
            if step % 2 == 0:
                distances.append([infos[a]["delta_s"] for a in env.possible_agents])
                energies.append([infos[a]["interval_energy"] for a in env.possible_agents])
        env.close()
        starts_arr, dist_arr, energy_arr = np.array(starts), np.array(distances), np.array(energies)
        for unit in range(n):
            per_unit[unit].append(PatternRecords(
                pattern=pattern_id, orientations=starts_arr[:, unit], action=forces[unit],
                observed_distance=dist_arr[:, unit], energy=energy_arr[:, unit],
            ))
    return per_unit


def run_pre_experiment(
    physics: CreatureConfig, selfex: SelfExConfig | None = None, settings: PreExperimentConfig | None = None,
    cache_dir: Path | None = None, refresh: bool = False,
) -> PreExperimentResult:
    """Returns each unit's initial repertoire, from the cache when it holds this key.

    Raises:
        ValueError: a pattern produced fewer intervals than antibodies are needed (blow-up).
    """
    selfex = selfex or SelfExConfig()
    settings = settings or PreExperimentConfig()
    if selfex.n_antibodies != selfex.antibodies_per_pattern * len(PATTERN_NAMES):
        raise ValueError(
            f"n_antibodies={selfex.n_antibodies} must equal antibodies_per_pattern x {len(PATTERN_NAMES)} patterns")
    directory = cache_dir or default_cache_dir()
    key = cache_key(physics, settings, selfex)
    path = directory / f"pre_experiment-{key}.npz"
    if path.exists() and not refresh:
        return PreExperimentResult(repertoire_store.load_all(path, physics.n_units), path, True, key)
    records = record_patterns(physics, settings)
    rng = np.random.default_rng(settings.seed)
    repertoires = tuple(seed_repertoire(unit_records, selfex.antibodies_per_pattern, rng) for unit_records in records)
    directory.mkdir(parents=True, exist_ok=True)
    write_bytes(path, repertoire_store.encode(repertoires))
    return PreExperimentResult(repertoires, path, False, key)
