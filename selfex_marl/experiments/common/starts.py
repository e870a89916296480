"""The starts: the one setting every study that draws its starts shares (``--start-noise``), and the
check of a study's seeds (:func:`check_seeds`).

A study's settings inherit :class:`StartNoise`, so the option is written once, here: its
help, its default and its check (``selfex_marl.cli.settings`` makes ``--start-noise`` of it).
A study that needs another default redefines the field with it and may add, under it, what
that default means.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from selfex_marl.config import CreatureConfig


@dataclass(frozen=True)
class StartNoise:
    """The starts a study's runs play from: the physics' ``reset_noise_scale``, set by the study.

    Raises:
        ValueError: ``start_noise`` outside [0, 1].
    """

    start_noise: float | None = 1.0
    """The starts' jitter (CreatureConfig.reset_noise_scale): 1, the calibration's, each seed its own start; 0, the paper's plain start for every seed.

    None: the physics' own ``reset_noise_scale``."""

    def __post_init__(self) -> None:
        noise = self.start_noise
        if noise is not None and (isinstance(noise, bool) or not isinstance(noise, (int, float))
                                  or not (math.isfinite(noise) and 0 <= noise <= 1)):
            raise ValueError(f"--start-noise must be a number in [0, 1], got {noise}")

    def on(self, physics: CreatureConfig) -> CreatureConfig:
        """``physics`` starting as :attr:`start_noise` says (its ``reset_noise_scale``)."""
        return physics if self.start_noise is None else replace(physics, reset_noise_scale=float(self.start_noise))


def check_seeds(option: str, seeds: Any) -> None:
    """Refuses ``seeds`` unless they are a non-empty tuple of distinct ints >= 0 (each seed one start).

    Raises:
        ValueError: naming ``option`` (e.g. ``"--seeds"``) and the seeds given.
    """
    if (not isinstance(seeds, tuple) or not seeds or len(set(seeds)) != len(seeds)
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
        raise ValueError(f"{option} must be distinct ints >= 0, got {seeds!r}")
