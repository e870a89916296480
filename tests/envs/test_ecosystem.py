"""Users' existing tools work on the environment unchanged (SuperSuit's wrappers and vector envs)."""

from __future__ import annotations

import numpy as np
import supersuit as ss

from selfex_marl.envs import creature_v0


def test_supersuit_wrappers_apply():
    env = ss.frame_stack_v2(ss.clip_actions_v0(creature_v0.parallel_env(n_units=3, max_intervals=2)), 2)
    observations, _ = env.reset(seed=0)
    assert observations["unit_0"].shape == (28,)
    observations, *_ = env.step({a: np.full(3, 5.0, np.float32) for a in env.agents})  # clipped, then L1-scaled
    assert np.all(np.isfinite(observations["unit_1"]))


def test_supersuit_vector_env_runs_an_episode():
    vec = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(creature_v0.parallel_env(n_units=3, max_intervals=2)),
        2, num_cpus=0, base_class="gymnasium",
    )
    observations, _ = vec.reset(seed=0)
    assert observations.shape == (6, 14)
    for _ in range(4):
        observations, rewards, terminations, truncations, _ = vec.step(np.zeros((6, 3), np.float32))
    assert rewards.shape == (6,) and not terminations.any()
    vec.close()


def test_supersuit_normalize_obs_accepts_the_env():
    env = ss.normalize_obs_v0(creature_v0.parallel_env(n_units=3, max_intervals=2))
    observations, _ = env.reset(seed=0)
    observations, *_ = env.step({a: np.array([1, 0, 0], np.float32) for a in env.agents})
    for obs in observations.values():
        assert np.all((obs >= 0.0) & (obs <= 1.0))
        assert obs[13] == 0.0  # the clock: -1 (phase N next) maps to 0
