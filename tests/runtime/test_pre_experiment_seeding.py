"""ΔS_exp seeding readings (SelfExConfig.expected_seeding) on the shared small pre-experiment."""

from __future__ import annotations

import numpy as np

from selfex_marl.agents import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.pre_experiment import PreExperimentConfig, run_pre_experiment

SMALL_CREATURE_UNITS = 4  # tests/conftest.py: the shared small pre-experiment


def _again(small_pre_experiment, seeding: str):
    return run_pre_experiment(
        CreatureConfig(n_units=SMALL_CREATURE_UNITS), SelfExConfig(expected_seeding=seeding),
        settings=PreExperimentConfig(intervals_per_pattern=10), cache_dir=small_pre_experiment.cache_path.parent,
    )


def test_seedings_change_only_expected_distance(small_pre_experiment) -> None:
    base = small_pre_experiment.repertoires
    for seeding in ("unperturbed", "pattern_mean"):
        result = _again(small_pre_experiment, seeding)
        assert result.from_cache and result.key == small_pre_experiment.key  # one cache file for every reading
        for rep, ref in zip(result.repertoires, base):
            np.testing.assert_array_equal(rep.conditions, ref.conditions)
            np.testing.assert_array_equal(rep.energy, ref.energy)
            for pattern in range(5):  # one value per pattern: its mean
                assert len(set(rep.expected_distance[rep.origin == pattern].tolist())) == 1


def test_pattern_mean_is_the_mean_of_all_perturbed_records(small_pre_experiment) -> None:
    # the 10-interval pre-experiment picks 10 of 10 records per pattern: the mean of the picks is the pattern mean
    result = _again(small_pre_experiment, "pattern_mean")
    for rep, ref in zip(result.repertoires, small_pre_experiment.repertoires):
        for pattern in range(5):
            picks = ref.expected_distance[ref.origin == pattern]
            np.testing.assert_allclose(rep.expected_distance[rep.origin == pattern], picks.mean(), rtol=1e-12)
