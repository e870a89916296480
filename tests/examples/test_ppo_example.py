"""The PPO training example (examples/ppo_parameter_sharing.py), when the ``rl`` extra is installed."""

from __future__ import annotations

import importlib.util
import json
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


@pytest.fixture(scope="module")
def messages_study():
    spec = importlib.util.spec_from_file_location("ppo_messages", EXAMPLE.with_name("ppo_messages.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_messages_study_holds_the_budget_writes_its_tables_and_resumes(messages_study, tmp_path, capsys):
    learned = [str(EXAMPLE.parents[1] / "docs" / "results" / "learned" / name)
               for name in ("policy.npz", "policy_silent.npz")]
    argv = ["--out", str(tmp_path), "--timesteps", "100", "--widths", "0", "2", "--seeds", "0", "--starts", "2",
            "--intervals", "2", "--train-intervals", "1", "--learned", *learned]
    assert messages_study.main(argv) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["rows"]) == {"PPO, width 0", "PPO, width 2", "Type1", "Type2", "Type3", "Type4", "Type5",
                                    "SelfEx", "learned (CMA-ES)"}
    assert summary["rows"]["learned (CMA-ES)"]["policies"] == 2
    assert all(summary["rows"][f"PPO, width {w}"]["energy"]["high"] <= 10 * 1.0 for w in (0, 2))  # 10 cubes, 1 each
    assert "PPO, width 2 − PPO, width 0" in summary["differences"]
    assert (tmp_path / "summary.md").read_text().count("| PPO, width") >= 2 and (tmp_path / "curves.png").exists()
    capsys.readouterr()
    assert messages_study.main(argv) == 0  # resumed: nothing trained again
    assert "training width" not in capsys.readouterr().out
    with pytest.raises(SystemExit):
        messages_study.main([*argv[:3], "200", *argv[4:]])  # another budget in the same folder: refused


@pytest.mark.parametrize("bad", [["--energy-budget", "0"], ["--widths", "-1"], ["--starts", "1"], ["--seeds", "0", "0"]])
def test_the_messages_study_refuses_bad_settings(messages_study, tmp_path, bad):
    with pytest.raises(SystemExit):
        messages_study.main(["--out", str(tmp_path), *bad])
    assert not any(tmp_path.iterdir())
