"""selfex search: the space, the headline judgement, requeueing, and a tiny search end to end."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import optuna
import pytest

from selfex_marl.agents import SelfExConfig
from selfex_marl.experiments.search import study as search
from selfex_marl.experiments.search import space as search_space
from selfex_marl.experiments.search.pareto import headline, judge

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_k_ext_follows_k_int_and_the_default_lies_in_the_space() -> None:
    config = search_space.config_of({"k_int": 0.25, "k_p": 2.0})
    assert (config.k_int, config.k_ext, config.k_p) == (0.25, 0.75, 2.0)
    params = search_space.params_of(SelfExConfig())
    assert search_space.in_space(params) and search_space.config_of(params) == SelfExConfig()  # 0.45 + 0.55 = 1
    assert not search_space.in_space({**params, "tie_on": "A"}) and not search_space.in_space({**params, "k_p": 50.0})


def test_headline_by_hand() -> None:
    patterns = {"a": {"energy_mean": 10.0, "avg_delta_s_mean": 0.2}, "b": {"energy_mean": 12.0, "avg_delta_s_mean": 0.3}}
    target = headline(patterns)
    assert target == {"cheapest_pattern_energy": 10.0, "energy_limit": 10.2, "best_pattern_avg_delta_s": 0.3}
    # the bound itself is allowed for energy; avgΔS must be strictly above the best pattern's
    assert judge({"energy_mean": 10.2, "avg_delta_s_mean": 0.31}, target)["meets"]
    assert not judge({"energy_mean": 10.0, "avg_delta_s_mean": 0.3}, target)["meets"]
    miss = judge({"energy_mean": 10.4, "avg_delta_s_mean": 0.27}, target)
    # excess (10.4 − 10.2)/10 = 0.02, gap (0.3 − 0.27)/0.3 = 0.1
    assert not miss["meets"]
    assert miss["energy_excess"] == pytest.approx(0.02) and miss["avg_delta_s_gap"] == pytest.approx(0.1)
    assert miss["shortfall"] == pytest.approx(0.12)


def test_unfinished_trials_are_failed_and_asked_again() -> None:
    study = optuna.create_study(directions=["minimize", "maximize"])
    trial = study.ask()
    params = {p.name: p.suggest(trial) for p in search_space.SPACE}
    assert search.requeue_unfinished(study) == 1
    assert study.trials[0].state == optuna.trial.TrialState.FAIL
    again = study.ask()
    assert {p.name: p.suggest(again) for p in search_space.SPACE} == params


def selfex(*args: str, cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "SELFEX_CACHE_DIR": str(cache)}
    return subprocess.run([sys.executable, "-m", "selfex_marl.cli", *args], capture_output=True, text=True,
                          timeout=300, env=env)


TINY = ("--physics", "n_units=3", "search", "--seeds", "0,1", "--holdout-seeds", "5-6", "--intervals", "3",
        "--workers", "2")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    out = tmp_path_factory.mktemp("search") / "out"
    result = selfex(*TINY, "--trials", "3", "--out", str(out), cache=cache)
    assert result.returncode == 0, result.stderr
    return out, cache, result


def test_tiny_search_writes_the_front(tiny) -> None:
    out, _, result = tiny
    study = optuna.load_study(study_name=search_space.STUDY_NAME, storage=f"sqlite:///{out / 'study.db'}")
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 3 and complete[0].user_attrs["reference"] == "default config"
    assert search_space.config_of(complete[0].params) == SelfExConfig()
    rows = list(csv.DictReader((out / "pareto.csv").open()))
    assert rows and {"trial", "tie_on", "k_ext", "train_energy_mean", "holdout_avg_delta_s_std",
                     "meets_headline"} <= set(rows[0])
    front = {t.number for t in study.best_trials}
    assert {int(r["trial"]) for r in rows} == front
    best = json.loads((out / "best.json").read_text())
    assert set(best) >= {"selfex", "train", "holdout", "headline", "target"}
    assert best["holdout"]["seeds"] == [5, 6] and best["train"]["seeds"] == [0, 1]
    assert (out / "front.png").read_bytes()[:8] == PNG_MAGIC
    assert "on the front" in result.stdout


def test_rerun_resumes_to_more_trials_without_rerunning_runs(tiny, tmp_path) -> None:
    shared, cache, _ = tiny
    out = tmp_path / "out"  # a copy: the other tests read the shared search as it was made
    shutil.copytree(shared, out)
    runs = out / "runs"
    before = {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json")}
    result = selfex(*TINY, "--trials", "4", "--out", str(out), cache=cache)
    assert result.returncode == 0, result.stderr
    assert "1 trials completed now" in result.stdout
    after = {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json")}
    assert {name: after[name] for name in before} == before  # nothing run twice


def test_a_study_of_other_settings_is_refused(tiny) -> None:
    out, cache, _ = tiny
    result = selfex("--physics", "n_units=3", "search", "--seeds", "0,1", "--holdout-seeds", "5-6", "--intervals", "4",
                    "--trials", "5", "--out", str(out), cache=cache)
    assert result.returncode == 2 and "other intervals" in result.stderr


@pytest.mark.parametrize(("args", "message"), [
    (("--seeds", "0,1", "--holdout-seeds", "1,2"), "must not repeat training seeds"),
    (("--seeds", "0,0"), "distinct"),
    (("--seeds", "a"), "expected seeds"),
])
def test_bad_seeds_are_named(tmp_path, args, message) -> None:
    result = selfex("search", "--trials", "1", *args, "--out", str(tmp_path / "o"), cache=tmp_path)
    assert result.returncode == 2 and message in result.stderr
