"""The PPO training example (examples/ppo_parameter_sharing.py), when the ``rl`` extra is installed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="the rl extra is not installed (pip install -e '.[rl]'); "
                                                "the PPO example needs stable-baselines3 and torch")

from selfex_marl.config import CreatureConfig  # noqa: E402 - after the skip

EXAMPLE = Path(__file__).parents[2] / "examples" / "ppo_parameter_sharing.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("ppo_parameter_sharing", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_time_limit_is_a_truncation_that_sb3_bootstraps_from(example):
    vec = example.make_agents_vec_env(CreatureConfig(n_units=2, max_intervals=1), creatures=2)
    vec.seed(0)
    vec.reset()
    for step in range(2):
        vec.step_async(np.zeros((4, 3), np.float32))
        _, _, dones, infos = vec.step_wait()
        assert dones.tolist() == [step == 1] * 4
        assert [info["TimeLimit.truncated"] for info in infos] == [step == 1] * 4
    assert all(info["terminal_observation"].shape == (14,) for info in infos)  # SB3 bootstraps from it


def test_seeded_training_runs_and_repeats_bit_for_bit(example):
    config = CreatureConfig(n_units=3, max_intervals=2)
    runs = [example.train(config, timesteps=48, seed=3, creatures=1, n_steps=8, batch_size=12, n_epochs=2)
            for _ in range(2)]
    (first, curve, rate), (second, _, _) = runs
    assert first.num_timesteps == 48 and rate > 0
    assert curve.points and all(np.isfinite(p["mean_return"]) for p in curve.points)
    for a, b in zip(first.policy.state_dict().values(), second.policy.state_dict().values()):
        assert a.numpy().tobytes() == b.numpy().tobytes()
    measured = example.evaluate_policy(example.ppo_actor(first), CreatureConfig(n_units=3, max_intervals=2))
    assert measured["intervals"] == 2 and 0 <= measured["energy"] <= 2 * 3


def test_lifting_pays_under_the_paper_reward_and_not_the_planar_one(example):
    measured = example.evaluate_policy(example.lift, CreatureConfig(n_units=3, max_intervals=3))
    assert measured["energy"] == 3 * 2 and measured["highest"] > 2.0  # it flies
    assert measured["return_paper"] > 0.5 and measured["return_planar"] < 0.05 * measured["return_paper"]
