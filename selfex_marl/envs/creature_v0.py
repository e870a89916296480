"""``creature_v0``: the versioned entry points, as PettingZoo environments expose them.

* :func:`parallel_env` — the native :class:`~selfex_marl.envs.creature.CreatureEnv`.
* :func:`raw_env` — the same environment as an AEC env (PettingZoo's converter).
* :func:`env` — :func:`raw_env` with PettingZoo's order-enforcing wrapper.

Keyword arguments are the fields of :class:`~selfex_marl.config.CreatureConfig`
(``n_units=3``, ``force_scale=...``), plus ``render_mode`` and PettingZoo's ``max_cycles``
(the episode length in steps, one step being one clock phase; default ``2 * max_intervals``).
"""

from __future__ import annotations

from pettingzoo import AECEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv

__all__ = ["CreatureEnv", "env", "parallel_env", "raw_env"]


def parallel_env(render_mode: str | None = None, max_cycles: int | None = None, **fields: object) -> CreatureEnv:
    """Returns the creature as a ``ParallelEnv``; ``fields`` are :class:`CreatureConfig` fields."""
    return CreatureEnv(CreatureConfig.from_kwargs(**fields), render_mode=render_mode, max_cycles=max_cycles)


def raw_env(render_mode: str | None = None, max_cycles: int | None = None, **fields: object) -> AECEnv:
    """Returns the creature as an AEC env without wrappers."""
    return parallel_to_aec_wrapper(parallel_env(render_mode=render_mode, max_cycles=max_cycles, **fields))


def env(render_mode: str | None = None, max_cycles: int | None = None, **fields: object) -> AECEnv:
    """Returns the creature as an AEC env with PettingZoo's usual order-enforcing wrapper."""
    return wrappers.OrderEnforcingWrapper(raw_env(render_mode=render_mode, max_cycles=max_cycles, **fields))
