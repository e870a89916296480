"""Controllers that misbehave the way a careless user's do, one way each.

Importable by name (``misbehaving:make_nan`` ...) once this folder is on ``sys.path``.
``DELAY`` is set by a test to a small number of seconds: a "blocking" call sleeps that
long, longer than the reply timeout the test gives.
"""

from __future__ import annotations

import time

import numpy as np

from selfex_marl.agents.controller import UnitAgent

BAD_FROM = 2
"""The interval from which a bad agent misbehaves (the ones before are measured)."""
DELAY = 3.0


class _Bad(UnitAgent):
    """Unit 0 returns ``force`` (or calls ``hook``) from interval :data:`BAD_FROM`; the others push gently."""

    def __init__(self, agent_id: str, force=None, blocks: bool = False, report=None) -> None:
        super().__init__(agent_id)
        self.force, self.blocks, self.report = force, blocks, report
        self.calls = 0

    def _bad(self) -> bool:
        return self.agent_id == "unit_0" and self.calls >= 2 * BAD_FROM

    def act(self, observation):
        bad, self.calls = self._bad(), self.calls + 1
        if bad and self.blocks:
            time.sleep(DELAY)
        if bad and self.force is not None:
            return self.force
        return np.array([0.1, 0.0, 0.0], dtype=np.float32)

    async def end_interval(self, command):
        return self.report if self._bad() else None


def _factory(**kwargs):
    def make(agent_ids, topology, seed, config):
        return {a: _Bad(a, **kwargs) for a in agent_ids}
    return make


make_nan = _factory(force=[np.nan, 0.0, 0.0])
make_inf = _factory(force=[0.0, np.inf, 0.0])
make_huge = _factory(force=[1e39, 0.0, 0.0])
make_blocking_act = _factory(blocks=True)
make_dict_report = _factory(report={"selected": 1})


def make_raising(agent_ids, topology, seed, config):
    raise RuntimeError("the factory broke")


def make_blocking(agent_ids, topology, seed, config):
    time.sleep(DELAY)
    return {}
