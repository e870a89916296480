"""A training step of the learned controller on a tiny budget, its resumption, and its decentralisation."""

from __future__ import annotations

from dataclasses import replace

import pytest

from selfex_marl.agents.learned import load_policy
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.learned.train import TrainSettings, score, train
from selfex_marl.runtime.executor import LocalExecutor
from selfex_marl.testing import check_decentralised

TINY = TrainSettings(hidden=2, width=2, popsize=3, episodes=1, intervals=2)
PHYSICS = replace(CreatureConfig(), n_units=3)


def test_a_tiny_training_writes_a_policy_and_resumes_to_the_same_result(tmp_path):
    with LocalExecutor(1) as executor:
        first = train(PHYSICS, TINY, 1, executor, tmp_path / "a", progress=False)
        resumed = train(PHYSICS, TINY, 2, executor, tmp_path / "a", progress=False)
        straight = train(PHYSICS, TINY, 2, executor, tmp_path / "b", progress=False)
    assert first["generations"] == 1 and resumed["generations"] == 2
    assert resumed["history"] == straight["history"]
    policy, meta = load_policy(tmp_path / "a" / "policy.npz")
    assert policy.width == 2 and meta["generations"] == 2 and "provenance" in meta
    assert meta["objective"]["measure"] == "net_travel" and meta["training_seeds"] == [1000]
    with pytest.raises(ValueError, match="other settings"):
        train(PHYSICS, replace(TINY, width=3), 3, LocalExecutor(1), tmp_path / "a", progress=False)


def test_the_score_penalises_energy_over_the_cheapest_pattern():
    run = {"n_units": 10, "net_travel": 0.2, "avg_delta_s": 0.3, "failed": False}
    assert score([{**run, "energy": 10.0}], "net_travel") == pytest.approx(0.2)
    assert score([{**run, "energy": 15.0}], "net_travel") == pytest.approx(0.2 - 0.5)
    assert score([{**run, "energy": 5.0, "failed": True}], "avg_delta_s") < -1


def test_the_learned_controller_is_decentralised_over_tcp():
    check_decentralised("learned", n_units=3, intervals=2, transport="tcp")
