"""SelfEx as a built-in controller, through the same door as any other.

Its factory builds one :class:`~selfex_marl.agents.unit_agents.SelfExAgent` per unit
(:func:`~selfex_marl.agents.unit_agents.make_selfex_agents`); its ``prepare`` gives them
their repertoires before the run starts: a file the options name (``"repertoires"``,
``selfex run --repertoires``), or the pre-experiment's cache for this creature (found,
or run now, under ``"cache_dir"``). Its constants come under ``"selfex"``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from selfex_marl.agents.controller import IMMUNE_STATE, UnitAgent
from selfex_marl.agents.unit_agents import make_selfex_agents, selfex_config_of
from selfex_marl.config import CreatureConfig
from selfex_marl.messaging.bus import ChainTopology
from selfex_marl.runtime.pre_experiment import load_repertoires, run_pre_experiment

LOG = logging.getLogger(__name__)


class SelfExController:
    """The ``selfex`` built-in (the controller API's factory, with ``prepare`` and its traits)."""

    run_options = frozenset({"selfex", "cache_dir", "repertoires"})
    telemetry = frozenset({IMMUNE_STATE})

    def __call__(self, agent_ids: Sequence[str], topology: ChainTopology, seed: int,
                 options: Mapping[str, Any]) -> dict[str, UnitAgent]:
        return make_selfex_agents(agent_ids, topology, seed, options)

    def prepare(self, physics: CreatureConfig, options: Mapping[str, Any]) -> dict[str, Any]:
        """``options`` with the constants as plain values and ``"repertoires"`` a checked file:
        the one given, or the pre-experiment's cache file (run now if not cached).

        Repertoires given in memory (a sequence, from the Python API) are kept as they are:
        they serve in-process runs only.

        Raises:
            ValueError: an unknown constant, a repertoire file that does not fit the creature,
                or a physics blow-up in the pre-experiment.
            OSError: the cache cannot be written.
        """
        selfex = selfex_config_of(options)
        prepared = {key: value for key, value in options.items() if key != "cache_dir"}
        source = options.get("repertoires")
        if source is not None and not isinstance(source, (str, os.PathLike)):
            return {**prepared, "selfex": selfex}
        if source is None:
            cache_dir = options.get("cache_dir")
            pre = run_pre_experiment(physics, selfex, cache_dir=Path(cache_dir) if cache_dir else None)
            LOG.info("pre-experiment: %s, %s", "cached" if pre.from_cache else "ran now", pre.cache_path)
        else:
            pre = load_repertoires(Path(source), physics, selfex)
        return {**prepared, "selfex": asdict(selfex), "repertoires": str(pre.cache_path)}
