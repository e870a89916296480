"""The pre-experimental phase: seeds every lymphnode from the five patterns (``docs/selfex.md``).

"each of the movement patterns described earlier are tested for a variable length of
time (in terms of multiples of T_eval) to determine utility values. During this phase,
external perturbations are applied randomly to the creature in order to obtain a large
interval of rotations as condition field of the antibodies."

Each pattern runs for ``intervals_per_pattern`` intervals with random perturbations on;
for every unit and interval we record the orientation at the start, the unit's action,
its ΔS and its energy, and :func:`~selfex_marl.agents.seeding.seed_repertoire` picks
``antibodies_per_pattern`` records per pattern spread over orientations. Each pattern
also runs once without perturbations; the unit's mean ΔS per pattern, perturbed and
not, is kept beside the repertoires for ``SelfExConfig.expected_seeding``.

The result depends only on the physics, these settings, the seed and the code, so it is
cached on disk under a key made of all four (``selfex pre-experiment`` says where). The
file also holds its key and is checked when read (every array there, with its shape and
dtype, and a valid repertoire); a file that fails, truncated, emptied or overwritten, is
rebuilt with a warning that names it.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from selfex_marl.agents import repertoire_store
from selfex_marl.agents.antibody import Repertoire
from selfex_marl.agents.config import SelfExConfig
from selfex_marl.agents.seeding import PatternRecords, expected_as, seed_repertoire
from selfex_marl.config import CreatureConfig, check_fields
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.patterns import PATTERN_NAMES, pattern_actions
from selfex_marl.provenance import provenance, versions
from selfex_marl.runtime.pattern_play import PatternBlowUp, play_pattern
from selfex_marl.runtime.io import code_digest, ensure_writable, write_bytes

CACHE_ENV = "SELFEX_CACHE_DIR"
CODE_PATHS = (
    "config.py", "patterns.py", "observation.py", "envs", "agents/antibody.py", "agents/seeding.py",
    "agents/equations.py", "agents/repertoire_store.py", "runtime/pattern_play.py", "runtime/pre_experiment.py",
)
"""The sources the repertoires come from: their digest is part of the cache key."""


class PhysicsBlowUp(ValueError):
    """The simulation blew up during the pre-experiment: these physics constants cannot seed SelfEx."""


class CacheWarning(UserWarning):
    """A pre-experiment cache file could not be read and is being rebuilt."""


def physics_overrides(physics: CreatureConfig) -> str:
    """The fields of ``physics`` that differ from the defaults, as ``--physics`` would set them."""
    default = CreatureConfig()
    changed = [f"{f.name}={getattr(physics, f.name)!r}" for f in fields(physics)
               if getattr(physics, f.name) != getattr(default, f.name)]
    return ", ".join(changed) if changed else "the default physics"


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
    """A digest of everything the repertoires depend on: physics (not the episode length,
    the episode's perturbations or the reward: the records hold the paper's ΔS whatever the
    reward), these settings, the code that makes them and the versions of the libraries
    that compute them (:func:`~selfex_marl.provenance.versions`)."""
    physics_fields = asdict(physics)
    for name in ("max_intervals", "perturbation_probability", "perturbation_strength", "reward"):
        physics_fields.pop(name)
    blob = json.dumps({
        "physics": physics_fields, "settings": asdict(settings),
        "antibodies_per_pattern": selfex.antibodies_per_pattern, "code": code_digest(CODE_PATHS),
        "versions": versions(physics.engine),
    }, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def record_patterns(physics: CreatureConfig, settings: PreExperimentConfig) -> list[list[PatternRecords]]:
    """Runs every pattern with perturbations; returns, per unit, one record set per pattern."""
    n = physics.n_units
    perturbed = replace(physics, max_intervals=settings.intervals_per_pattern,
                        perturbation_probability=settings.perturbation_probability,
                        perturbation_strength=settings.perturbation_strength)
    per_unit: list[list[PatternRecords]] = [[] for _ in range(n)]
    seeds = np.random.SeedSequence(settings.seed).generate_state(len(PATTERN_NAMES))
    for pattern_id, name in enumerate(PATTERN_NAMES):
        env = CreatureEnv(perturbed)
        try:
            played = list(play_pattern(env, name, seed=int(seeds[pattern_id])))
        except PatternBlowUp as exc:
            raise PhysicsBlowUp(
                f"the pre-experiment stopped at pattern {name}, interval {exc.interval}: {exc.error}; "
                f"physics: {physics_overrides(physics)}; change the --physics values") from None
        finally:
            env.close()
        forces = pattern_actions(name, n)
        starts = [i.orientations for i in played]
        distances, energies = [i.delta_s for i in played], [i.energy for i in played]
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

    A cache file that cannot be read or fails its checks is rebuilt, with a
    :class:`CacheWarning` naming it.

    Raises:
        PhysicsBlowUp: the simulation blew up under one of the patterns (a ValueError).
        ValueError: ``n_antibodies`` is not ``antibodies_per_pattern`` per pattern.
        OSError: the cache file cannot be written (checked before the phase runs), or
            is not a regular file (a FIFO, a device, a folder).
    """
    selfex = selfex or SelfExConfig()
    settings = settings or PreExperimentConfig()
    if selfex.n_antibodies != selfex.antibodies_per_pattern * len(PATTERN_NAMES):
        raise ValueError(
            f"n_antibodies={selfex.n_antibodies} must equal antibodies_per_pattern x {len(PATTERN_NAMES)} patterns")
    directory = cache_dir or default_cache_dir()
    key = cache_key(physics, settings, selfex)
    path = directory / f"pre_experiment-{key}.npz"
    if path.exists() and not path.is_file():  # reading a FIFO would block, writing one too
        raise OSError(f"pre-experiment cache {str(path)!r} is not a regular file; remove it, or choose another "
                      f"folder with --cache-dir or ${CACHE_ENV}")
    if path.exists() and not refresh:
        try:
            repertoires = repertoire_store.load_checked(path, physics.n_units, key, selfex.n_antibodies)
            means = repertoire_store.load_pattern_means(path)
            return PreExperimentResult(_seeded(repertoires, means, selfex), path, True, key)
        except repertoire_store.CorruptStore as exc:
            warnings.warn(f"pre-experiment cache {str(path)!r} is unreadable ({exc}); rebuilding it",
                          CacheWarning, stacklevel=2)
    ensure_writable(path, "pre-experiment cache (--cache-dir or $" + CACHE_ENV + ")")
    records = record_patterns(physics, settings)
    rng = np.random.default_rng(settings.seed)
    repertoires = tuple(seed_repertoire(unit_records, selfex.antibodies_per_pattern, rng) for unit_records in records)
    unperturbed = record_patterns(physics, replace(settings, perturbation_probability=0.0))
    means = {
        "perturbed": np.array([[r.observed_distance.mean() for r in unit] for unit in records]),
        "unperturbed": np.array([[r.observed_distance.mean() for r in unit] for unit in unperturbed]),
    }
    write_bytes(path, repertoire_store.encode(repertoires, key, means, provenance(physics, settings, selfex)))
    return PreExperimentResult(_seeded(repertoires, means, selfex), path, False, key)


def load_repertoires(path: Path, physics: CreatureConfig, selfex: SelfExConfig | None = None) -> PreExperimentResult:
    """Each unit's initial repertoire from ``path``, a pre-experiment cache file made earlier,
    maybe elsewhere, instead of running the pre-experiment.

    The pre-experiment plays every pattern for many intervals, so its repertoires carry a
    CPU's last bits far (another CPU gives other antibodies); runs that must match across
    machines start from one file.

    Raises:
        ValueError: the file cannot be read, or does not hold ``physics.n_units`` repertoires
            of ``selfex.n_antibodies`` antibodies.
    """
    selfex = selfex or SelfExConfig()
    try:
        repertoires = repertoire_store.load_checked(path, physics.n_units, None, selfex.n_antibodies)
        means = repertoire_store.load_pattern_means(path)
    except repertoire_store.CorruptStore as exc:
        raise ValueError(f"--repertoires {str(path)!r} is not a pre-experiment file for this creature: {exc}") from None
    key = hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
    return PreExperimentResult(_seeded(repertoires, means, selfex), Path(path), True, f"file-{key}")


def _seeded(repertoires: tuple[Repertoire, ...], means: dict[str, np.ndarray],
            selfex: SelfExConfig) -> tuple[Repertoire, ...]:
    """The repertoires with ΔS_exp as ``selfex.expected_seeding`` reads it."""
    return tuple(expected_as(rep, selfex.expected_seeding, {kind: m[unit] for kind, m in means.items()})
                 for unit, rep in enumerate(repertoires))
