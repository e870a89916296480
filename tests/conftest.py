"""Shared test settings (headless rendering) and the one small pre-experiment tests share."""

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from selfex_marl.config import CreatureConfig  # noqa: E402 - after MUJOCO_GL is set
from selfex_marl.experiments.pre_experiment import (  # noqa: E402
    PreExperimentConfig,
    run_pre_experiment,
)

SMALL_CREATURE_UNITS = 4


@pytest.fixture(scope="session")
def small_pre_experiment(tmp_path_factory):
    """The pre-experiment of a 4-unit creature, short (10 intervals per pattern), cached in a temp folder.

    Its repertoires fit any 4-unit physics with the default constants: the episode length
    is not part of the cache key.
    """
    return run_pre_experiment(
        CreatureConfig(n_units=SMALL_CREATURE_UNITS), settings=PreExperimentConfig(intervals_per_pattern=10),
        cache_dir=tmp_path_factory.mktemp("cache"),
    )
