"""``selfex run --transport tcp --verify``: a real tcp run checked against its in-process twin.

The tcp run (one process per unit) and an in-process replay of it with the same controller,
config and seed must agree bit for bit: trajectories, every message, the interval reports
and the measures. State shared outside messages (a module-level variable, a class
attribute, an object found through gc) or a controller that behaves otherwise in an agent
process breaks that agreement, and :func:`compare_with_twin` says where first.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from selfex_marl.config import CreatureConfig
from selfex_marl.distributed.faults import Fault, check_faults, parse_fault
from selfex_marl.envs.creature_model import unit_name
from selfex_marl.runtime.compare import first_difference
from selfex_marl.runtime.result import EpisodeResult
from selfex_marl.runtime.runner import run_episode

DIFFERS = 3
"""Exit status of ``selfex run --verify`` when the tcp run and its twin differ."""


def check_transport(transport: str, fault_texts: Sequence[str], verify: bool, physics: CreatureConfig) -> list[Fault]:
    """The faults to inject, refusing what the transport cannot do (ValueError, exit 2)."""
    if fault_texts and transport != "tcp":
        raise ValueError("--inject-fault needs --transport tcp (in-process agents share one process)")
    if verify and transport != "tcp":
        raise ValueError("--verify needs --transport tcp: it compares a tcp run with its in-process twin")
    if verify and fault_texts:
        raise ValueError("--verify compares a whole run with its in-process twin, which loses no agent: "
                         "drop --inject-fault")
    agents = [unit_name(i) for i in range(physics.n_units)]
    return list(check_faults([parse_fault(text) for text in fault_texts], agents, physics.max_intervals))


def compare_with_twin(tcp: EpisodeResult, controller: str, physics: CreatureConfig, seed: int,
                      options: Mapping[str, Any]) -> str | None:
    """Replays ``tcp``, a whole run with its messages recorded, in-process: what differs first, or None.

    ``options`` are the controller's prepared config, the ones the tcp run's agents got;
    each difference reads ``tcp value vs in-process value``.
    """
    twin = run_episode(controller, physics, seed, options=options, record_messages=True)
    if twin.failure:
        return f"the in-process twin stopped: {twin.failure}"
    return first_difference(tcp, twin)
