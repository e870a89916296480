"""Seeding one lymphnode from the pre-experimental phase (``docs/selfex.md``, "The pre-experimental phase").

Each pattern was run with random perturbations; every interval gave one record of the
unit's orientation at its start, the observed ΔS and the energy. Per pattern, a few
records spread over orientations become antibodies.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from selfex_marl.agents.antibody import Repertoire
from selfex_marl.agents.equations import orientation_distance


@dataclass(frozen=True, slots=True, eq=False)
class PatternRecords:
    """The pre-experiment observations of one unit under one movement pattern.

    Raises:
        ValueError: on inconsistent shapes or a negative pattern id.
    """

    pattern: int
    """Pattern id, 0..4 for Type1..Type5; becomes the antibodies' ``origin``."""
    orientations: NDArray[np.float64]
    """(K, 4) unit quaternions (w, x, y, z): the unit's orientation at each interval's start."""
    action: NDArray[np.float64]
    """(2, 3) this unit's force per phase (P, N) under the pattern, paper frame."""
    observed_distance: NDArray[np.float64]
    """(K,) ΔS observed in each interval."""
    energy: NDArray[np.float64]
    """(K,) EnC observed in each interval."""

    def __post_init__(self) -> None:
        if not isinstance(self.pattern, (int, np.integer)) or self.pattern < 0:
            raise ValueError(f"PatternRecords.pattern must be an int >= 0, got {self.pattern!r}")
        for name in ("orientations", "action", "observed_distance", "energy"):
            object.__setattr__(self, name, np.array(getattr(self, name), dtype=np.float64))
        k = len(self.observed_distance)
        shapes = {"orientations": (k, 4), "action": (2, 3), "observed_distance": (k,), "energy": (k,)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"PatternRecords.{name} must have shape {shape}, got {getattr(self, name).shape}")


def seed_repertoire(records: Sequence[PatternRecords], per_pattern: int, rng: np.random.Generator) -> Repertoire:
    """Builds a unit's initial antibodies: ``per_pattern`` per pattern, in the order given.

    Within a pattern the records are picked by farthest-point sampling with the eq. 1(a)
    distance, from a starting record drawn with ``rng``, so the conditions spread over the
    visited orientations. Each antibody takes its record's orientation as condition, the
    observed ΔS as ΔS_exp and the observed energy as EnC.

    Args:
        records: one entry per pattern, distinct pattern ids.
        per_pattern: antibodies per pattern (SelfExConfig.antibodies_per_pattern).
        rng: the only source of randomness.

    Raises:
        ValueError: no records, duplicate pattern ids, ``per_pattern`` < 1, or a pattern
            with fewer than ``per_pattern`` records. The repertoire's own checks (unit
            quaternions, |m|_1 <= 1, EnC in [0, 2]) also raise ValueError.
    """
    if not records:
        raise ValueError("seed_repertoire needs records of at least one pattern")
    if per_pattern < 1:
        raise ValueError(f"per_pattern must be >= 1, got {per_pattern}")
    patterns = [r.pattern for r in records]
    if len(set(patterns)) != len(patterns):
        raise ValueError(f"pattern ids must be distinct, got {patterns}")
    picks = []
    for rec in records:
        if len(rec.observed_distance) < per_pattern:
            raise ValueError(
                f"pattern {rec.pattern} has {len(rec.observed_distance)} records, "
                f"{per_pattern} needed: run its pre-experiment for more intervals"
            )
        picks.append(_farthest_points(rec.orientations, per_pattern, rng))
    return Repertoire(
        conditions=np.concatenate([r.orientations[i] for r, i in zip(records, picks)]),
        actions=np.concatenate([np.broadcast_to(r.action, (per_pattern, 2, 3)) for r in records]),
        expected_distance=np.concatenate([r.observed_distance[i] for r, i in zip(records, picks)]),
        energy=np.concatenate([r.energy[i] for r, i in zip(records, picks)]),
        origin=np.repeat(patterns, per_pattern),
    )


def with_pattern_expectations(repertoire: Repertoire, pattern_means: NDArray[np.float64]) -> Repertoire:
    """The repertoire with every seeded antibody's ΔS_exp set to its pattern's mean.

    Args:
        repertoire: antibodies whose ``origin`` is a pattern id (mutants keep their value).
        pattern_means: ΔS per pattern id, e.g. the unit's mean over a pre-experiment run.
    """
    means = np.asarray(pattern_means, dtype=np.float64)
    seeded = repertoire.origin >= 0
    expected = repertoire.expected_distance.copy()
    expected[seeded] = means[repertoire.origin[seeded]]
    return Repertoire(repertoire.conditions, repertoire.actions, expected, repertoire.energy, repertoire.origin)


def expected_as(repertoire: Repertoire, seeding: str, pattern_means: Mapping[str, NDArray[np.float64]]) -> Repertoire:
    """The repertoire with ΔS_exp as ``SelfExConfig.expected_seeding`` reads it.

    Args:
        seeding: ``"perturbed"`` (the repertoire as seeded), ``"unperturbed"`` or ``"pattern_mean"``.
        pattern_means: ``"perturbed"`` and ``"unperturbed"`` -> this unit's mean ΔS per pattern id.

    Raises:
        KeyError: the means this reading needs are missing.
    """
    if seeding == "perturbed":
        return repertoire
    return with_pattern_expectations(repertoire, pattern_means["unperturbed" if seeding == "unperturbed" else "perturbed"])


def _farthest_points(orientations: NDArray[np.float64], count: int, rng: np.random.Generator) -> NDArray[np.intp]:
    """Indices of ``count`` distinct rows, each the farthest (eq. 1(a)) from those already picked."""
    picked = [int(rng.integers(len(orientations)))]
    nearest = orientation_distance(orientations, orientations[picked[0]])
    nearest[picked[0]] = -np.inf  # never pick a row twice, even among duplicates
    for _ in range(count - 1):
        picked.append(int(np.argmax(nearest)))
        nearest = np.minimum(nearest, orientation_distance(orientations, orientations[picked[-1]]))
        nearest[picked[-1]] = -np.inf
    return np.array(picked)


def unit_generator(seed: int, n_units: int, unit: int) -> np.random.Generator:
    """The generator of unit ``unit``'s lymphnode for a run seeded with ``seed``.

    One rule for every transport, so that a run in one process and a run with one process
    per lymphnode draw the same numbers.
    """
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(n_units)[unit])
