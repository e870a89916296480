"""The agents: the public controller API (``controller.py``: :class:`UnitAgent`, the
factory signature, :func:`unit_rng`), the built-in agents (``unit_agents.py``), and the
immune side of SelfEx: antibodies, lymphnodes and their seeding; no physics here.
Controllers are found by name in :mod:`selfex_marl.runtime.registry`."""

from selfex_marl.agents import repertoire_store
from selfex_marl.agents.antibody import ORIGIN_ALPHA, ORIGIN_BETA, Repertoire
from selfex_marl.agents.config import ENVIRONMENT_TERMS, EnvironmentTerm, SelfExConfig
from selfex_marl.agents.controller import ControllerFactory, UnitAgent, unit_rng
from selfex_marl.agents.lymphnode import Feedback, Lymphnode
from selfex_marl.agents.seeding import PatternRecords, seed_repertoire

__all__ = [
    "ENVIRONMENT_TERMS",
    "ORIGIN_ALPHA",
    "ORIGIN_BETA",
    "ControllerFactory",
    "EnvironmentTerm",
    "Feedback",
    "Lymphnode",
    "PatternRecords",
    "Repertoire",
    "SelfExConfig",
    "UnitAgent",
    "repertoire_store",
    "seed_repertoire",
    "unit_rng",
]
