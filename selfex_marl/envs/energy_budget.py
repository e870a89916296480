"""An energy budget per cube and interval, held by construction, for learners that step the env.

The cheapest pattern, Type3, spends 1 per cube per interval (EnC_tot 10 on 10 cubes), and
the paper's claim is travel at less energy. A learner that only sees eq. 1(b)'s reward,
``ΔS / (1 + EnC)``, trades energy for distance and may spend more. :class:`EnergyBudget`
makes it impossible instead: each cube's force is scaled down to what is left of its
interval's budget (:func:`selfex_marl.energy.within_budget`), so phase N gets what phase P
left, and ``EnC_tot <= n_units * per_interval`` on every horizon. The learned controller
of :mod:`selfex_marl.agents.learned` holds its budget with the same function.

    env = EnergyBudget(creature_v0.parallel_env(reward="planar"), per_interval=1.0)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from selfex_marl.energy import check_budget, within_budget
from selfex_marl.envs.creature import limit_l1
from selfex_marl.observation import FORCE


class EnergyBudget(BaseParallelWrapper):
    """The creature's ParallelEnv with each cube's energy per interval at most ``per_interval``.

    Each step, each cube's force (the first three entries of its action, first limited to an
    L1 norm of 1 as the environment limits it; message floats, with the channel on, are
    left alone) is scaled down to what is left of the cube's budget for the interval,
    counted from the energy the environment reports (``info["energy"]``); the count starts
    again after each N step. Spaces, observations,
    rewards and infos are the environment's; ``infos[agent]["budget_left"]`` says what is
    left of the interval's budget after the step (``per_interval`` again after an N step).
    An action the environment would refuse (a wrong shape, a NaN, an unknown agent) is
    passed on unchanged, so its error is the environment's.

    Args:
        env: the creature's ParallelEnv (``creature_v0.parallel_env(...)``), or a wrapper of it.
        per_interval: the budget, a finite number > 0 (1: Type3's spend per cube).

    Raises:
        ValueError: a budget that is not a finite number > 0.
    """

    def __init__(self, env, per_interval: float = 1.0) -> None:
        if per_interval is None:
            raise ValueError("the energy budget must be a number (energy per cube and interval), got None")
        self.per_interval = check_budget(per_interval)
        super().__init__(env)
        self._spent: dict[Any, float] = {}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        self._spent = {agent: 0.0 for agent in self.env.possible_agents}
        return observations, infos

    def step(self, actions: dict[Any, Any]):
        budgeted = {agent: self._budgeted(agent, action) for agent, action in actions.items()}
        observations, rewards, terminations, truncations, infos = self.env.step(budgeted)
        for agent, info in infos.items():
            if "energy" in info:
                self._spent[agent] = 0.0 if info["phase"] == "N" else self._spent[agent] + info["energy"]
            info["budget_left"] = self.per_interval - self._spent.get(agent, 0.0)
        return observations, rewards, terminations, truncations, infos

    def _budgeted(self, agent: Any, action: Any) -> Any:
        """``action`` with its force within what is left of ``agent``'s budget (unchanged when not an
        action the environment takes)."""
        array = np.asarray(action)
        if (agent not in self._spent or array.ndim != 1 or array.shape[0] < FORCE.stop
                or array.dtype.kind not in "fiu" or not np.isfinite(array).all()):
            return action
        force = limit_l1(array[FORCE].astype(np.float64))  # the env's own limit first, then the budget
        budgeted = within_budget(force, self.per_interval - self._spent[agent])
        return np.concatenate([budgeted, array[FORCE.stop:]])  # the messages as given
