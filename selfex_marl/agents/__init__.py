"""The immune side of SelfEx: antibodies, lymphnodes and their seeding; no physics here."""

from selfex_marl.agents import repertoire_store
from selfex_marl.agents.antibody import ORIGIN_ALPHA, ORIGIN_BETA, Repertoire
from selfex_marl.agents.config import ENVIRONMENT_TERMS, EnvironmentTerm, SelfExConfig
from selfex_marl.agents.lymphnode import Feedback, Lymphnode
from selfex_marl.agents.seeding import PatternRecords, seed_repertoire

__all__ = [
    "ENVIRONMENT_TERMS",
    "ORIGIN_ALPHA",
    "ORIGIN_BETA",
    "EnvironmentTerm",
    "Feedback",
    "Lymphnode",
    "PatternRecords",
    "Repertoire",
    "SelfExConfig",
    "repertoire_store",
    "seed_repertoire",
]
