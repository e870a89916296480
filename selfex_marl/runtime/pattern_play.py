"""Plays one of Table 1's patterns on an environment, interval by interval: the one loop the
pre-experiment (its records) and the calibration (its avgΔS) both read.

What each interval gives comes from the environment's ``infos`` (``delta_s``,
``interval_energy``), so the numbers are the ones every other run reports.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.observation import ORIENTATION, with_silence
from selfex_marl.patterns import pattern_actions


class PatternBlowUp(ValueError):
    """The physics blew up while a pattern played (``pattern``, ``interval``, ``error`` say where and how)."""

    def __init__(self, pattern: str, interval: int, error: str) -> None:
        super().__init__(f"{pattern}: {error} after {interval} intervals")
        self.pattern, self.interval, self.error = pattern, interval, error


@dataclass(frozen=True)
class PatternInterval:
    """What one interval of a pattern gave, per unit in chain order."""

    orientations: NDArray[np.float64]
    """(n, 4): each unit's orientation (its observation's) at the interval's start."""
    delta_s: NDArray[np.float64]
    """(n,): each unit's ΔS over the interval (m)."""
    energy: NDArray[np.float64]
    """(n,): each unit's energy over the interval."""


def play_pattern(env: CreatureEnv, name: str, *, seed: int,
                 options: Mapping[str, Any] | None = None) -> Iterator[PatternInterval]:
    """Resets ``env`` (``seed``, ``options``, e.g. a start) and plays pattern ``name`` for its
    ``max_intervals``, yielding each interval.

    Raises:
        PatternBlowUp: the physics blew up (nothing is yielded for that interval).
    """
    forces = pattern_actions(name, env.config.n_units)
    observations, _ = env.reset(seed=seed, options=options)
    agents, interval = env.possible_agents, 0
    while env.agents:
        orientations = np.stack([observations[a][ORIENTATION] for a in agents])
        for phase in (0, 1):
            observations, _, _, _, infos = env.step({a: with_silence(forces[i, phase], env.config.message_width)
                                                     for i, a in enumerate(env.agents)})
            error = next((info["physics_error"] for info in infos.values() if "physics_error" in info), None)
            if error:
                raise PatternBlowUp(name, interval, error)
        yield PatternInterval(orientations, np.array([infos[a]["delta_s"] for a in agents]),
                              np.array([infos[a]["interval_energy"] for a in agents]))
        interval += 1
