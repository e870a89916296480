"""Policies of the environment's channel (width 2) for the tests, importable by name in agent processes.

``env_policies:make_agents`` talks; ``make_wrong_length`` answers the old 3 floats;
``make_silent`` is a policy of width 0; ``make_deaf`` ignores what it hears; ``make_nan_message`` puts a NaN in ``unit_1``'s message towards ``unit_0``.
"""

from __future__ import annotations

import numpy as np

from selfex_marl.agents.env_policy import EnvPolicyController
from selfex_marl.observation import action_size

WIDTH = 2


def linear_policy(agent_id, options):
    """A fixed float32 tanh-linear map whose force leans on what it heard (the received tail) as much as on the rest.

    Its weights fit the first observation's length (so any ``observe_neighbours``)."""
    weights = []

    def policy(observation):
        if not weights:
            w = np.random.default_rng(7).normal(0, 0.5, (action_size(WIDTH), observation.size)).astype(np.float32)
            w[:, -2 * WIDTH:] *= 8  # messages matter: a path that drops them drifts at once
            weights.append(w)
        return np.tanh(weights[0] @ observation.astype(np.float32))

    return policy


def silent_policy(agent_id, options):
    return lambda observation: np.tanh(3 * observation[4:7]).astype(np.float32)  # from its own position


def deaf_policy(agent_id, options):
    policy = linear_policy(agent_id, options)
    return lambda observation: policy(np.concatenate([observation[:-2 * WIDTH], np.zeros(2 * WIDTH)]))


def wrong_length(agent_id, options):
    return lambda observation: np.zeros(3, np.float32)


def nan_message(agent_id, options):
    policy = linear_policy(agent_id, options)

    def bad(observation):
        action = policy(observation)
        action[3] = np.nan if agent_id == "unit_1" else action[3]
        return action

    return bad


make_agents = EnvPolicyController(linear_policy, WIDTH)
make_silent = EnvPolicyController(silent_policy, 0)
make_deaf = EnvPolicyController(deaf_policy, WIDTH)
make_wrong_length = EnvPolicyController(wrong_length, WIDTH)
make_nan_message = EnvPolicyController(nan_message, WIDTH)
