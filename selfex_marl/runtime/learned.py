"""The learned modular controller as a built-in (``learned``), through the same door as any other.

Every cube runs the same small network (:mod:`selfex_marl.agents.learned`). Its ``prepare``
reads the policy file the options names (``"policy"``: a path; default: the policy
committed with the package, :data:`DEFAULT_POLICY`) and puts its weights into the options,
so the agents of a tcp run get them with the rest of it. ``"mute": true`` zeroes every
message the cubes send (the talking ablation); ``"budget"`` (energy per cube and interval,
or null for none) runs the policy under another budget than its file's; weights given
inline (``"hidden"``, ``"width"``, ``"weights"``, as training passes them) are used as they are.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from selfex_marl.agents.controller import UnitAgent
from selfex_marl.agents.learned import load_policy, make_learned_agents
from selfex_marl.energy import check_budget
from selfex_marl.config import CreatureConfig
from selfex_marl.messaging.bus import ChainTopology

DEFAULT_POLICY = Path(__file__).with_name("policies") / "learned.npz"
"""The policy ``selfex run --controller learned`` runs unless the options names another
(trained on 10 cubes; docs/learned.md says how and how well it does)."""
KEYS = frozenset({"policy", "mute", "hidden", "width", "weights", "budget"})


def policy_config(options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` with the weights (and budget) of its policy file inline (nothing read if the weights are
    there already; a ``"budget"`` given wins over the file's).

    Raises:
        ValueError: an unknown key, a bad budget, or a policy file that cannot be read or is not a policy.
    """
    unknown = sorted(set(options) - KEYS)
    if unknown:
        raise ValueError(f"unknown learned setting(s) {unknown}; known: {sorted(KEYS)}")
    options = dict(options)
    if "weights" not in options:
        path = Path(options.get("policy") or DEFAULT_POLICY)
        policy, _ = load_policy(path)
        options = {**policy.to_config(), **options, "policy": str(path)}
    if options.get("budget") is not None:
        options["budget"] = check_budget(options["budget"])
    options["mute"] = bool(options.get("mute", False))
    return options


class LearnedController:
    """The ``learned`` built-in (the controller API's factory, with ``prepare``)."""

    def __call__(self, agent_ids: Sequence[str], topology: ChainTopology, seed: int,
                 options: Mapping[str, Any]) -> dict[str, UnitAgent]:
        return make_learned_agents(agent_ids, topology, seed, policy_config(options))

    def prepare(self, physics: CreatureConfig, options: Mapping[str, Any]) -> dict[str, Any]:
        """``options`` with the policy's weights inline (:func:`policy_config`)."""
        return policy_config(options)
