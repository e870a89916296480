"""selfex search --objective constrained: constraints, convergence, the pick, the seed sets, and a tiny search end to end."""

from __future__ import annotations

import json
import math

import optuna
import pytest

from selfex_marl.agents import SelfExConfig
from selfex_marl.cli.arguments import read_best_selfex
from selfex_marl.experiments.search import constrained
from selfex_marl.experiments.search import space as search_space
from tests.experiments.test_search import selfex

optuna.logging.set_verbosity(optuna.logging.WARNING)


def told(values_energies: list[tuple[float, float]], limit: float, std: float = 0.02) -> optuna.Study:
    """A constrained study whose trials have these (score, mean EnC_tot), told as ``search._tell`` does."""
    study = optuna.create_study(direction="maximize")
    for value, energy in values_energies:
        trial = study.ask()
        trial.suggest_float("x", 0, 1)
        trial.set_user_attr("train", {"energy_mean": energy, "avg_delta_s_std": std, "seeds": [0, 1, 2, 3]})
        trial.set_constraint(search_space.CONSTRAINT, energy - limit)
        study.tell(trial, value)
    return study


def test_the_objective_names_its_study_and_refuses_nonsense() -> None:
    assert search_space.Objective().study_name == "selfex-search"
    assert search_space.Objective("constrained", "net_travel", 10.2).study_name == "selfex-search-constrained"
    assert search_space.Objective("constrained", energy_limit=10.2).directions == [optuna.study.StudyDirection.MAXIMIZE]
    with pytest.raises(ValueError, match="objective must be one of"):
        search_space.Objective("fastest")
    with pytest.raises(ValueError, match="measure must be one of"):
        search_space.Objective("constrained", "speed", 10.0)
    with pytest.raises(ValueError, match="finite energy limit"):
        search_space.Objective("constrained")


def test_convergence_tracks_the_best_feasible_score_only() -> None:
    # limit 10.2: trial 0 infeasible (score 0.9 ignored), 1 feasible 0.3, 2 feasible 0.2, 3 feasible 0.35
    study = told([(0.9, 11.0), (0.3, 10.0), (0.2, 10.2), (0.35, 9.0)], limit=10.2)
    rows = constrained.convergence(study.trials, "avg_delta_s")
    assert [r["feasible"] for r in rows] == [False, True, True, True]  # the limit itself is allowed
    assert math.isnan(rows[0]["best_feasible"])
    assert [r["best_feasible"] for r in rows[1:]] == [0.3, 0.3, 0.35]
    csv = constrained.format_convergence(rows).splitlines()
    assert csv[0] == "trial,value,energy,feasible,best_feasible" and csv[1] == "0,0.9,11,False,"


def test_stall_compares_the_last_quarter_gain_with_the_noise() -> None:
    # 8 trials, all feasible; the last quarter starts after trial 5 (best 0.30), ends at 0.31:
    # gain 0.01; noise of the best (σ 0.02 over 4 runs) = 0.02 / 2 = 0.01 -> not below it
    values = [0.1, 0.2, 0.25, 0.28, 0.29, 0.30, 0.30, 0.31]
    rows = constrained.convergence(told([(v, 10.0) for v in values], 10.2).trials, "avg_delta_s")
    result = constrained.stall(rows)
    assert result["from_trial"] == 5
    assert result["gain_last_quarter"] == pytest.approx(0.01) and result["noise"] == pytest.approx(0.01)
    assert not result["stalled"]
    flat = constrained.convergence(told([(v, 10.0) for v in [*values[:6], 0.30, 0.305]], 10.2).trials, "avg_delta_s")
    assert constrained.stall(flat)["stalled"]  # gain 0.005 < 0.01
    never = constrained.convergence(told([(0.5, 12.0)], 10.2).trials, "avg_delta_s")
    assert not constrained.stall(never)["stalled"] and math.isnan(constrained.stall(never)["noise"])


def test_rank_puts_feasible_trials_first_then_the_least_over_budget() -> None:
    study = told([(0.9, 11.0), (0.3, 10.0), (0.5, 10.5), (0.35, 9.0)], limit=10.2)
    ranked = sorted(study.trials, key=lambda t: constrained.rank(t, 10.2))
    assert [t.number for t in ranked] == [3, 1, 2, 0]


def candidate(name, energy: float, delta_s: float) -> dict:
    cell = lambda v: {"mean": v, "low": v, "high": v}  # noqa: E731
    return {"trial": name, "validation": {"energy": cell(energy), "avg_delta_s": cell(delta_s),
                                          "net_travel": cell(delta_s / 2)}}


def test_the_pick_is_the_best_within_the_validation_limit_else_the_cheapest() -> None:
    candidates = [candidate(1, 10.5, 0.5), candidate(2, 10.1, 0.3), candidate(3, 9.0, 0.2)]
    assert constrained.pick(candidates, 10.2, "avg_delta_s")["trial"] == 2
    assert constrained.pick(candidates, 8.0, "avg_delta_s")["trial"] == 3  # none within: least energy
    assert constrained.pick(candidates, 11.0, "net_travel")["trial"] == 1


def test_the_three_seed_sets_must_be_apart() -> None:
    def settings(**values):
        return search_space.Settings(objective="constrained", **values)

    settings(seeds=(0, 1), validation_seeds=(5, 6), test_seeds=(7, 8))
    with pytest.raises(ValueError, match="--seeds and --test-seeds must be apart, both have \\[1\\]"):
        settings(seeds=(0, 1), validation_seeds=(5, 6), test_seeds=(1, 8))
    with pytest.raises(ValueError, match="--validation-seeds and --test-seeds"):
        settings(seeds=(0,), validation_seeds=(5, 6), test_seeds=(6,))
    with pytest.raises(ValueError, match="--seeds and --test-seeds"):  # the default training seeds, 100-104
        settings(test_seeds=(104,))
    with pytest.raises(ValueError, match="--finalists"):
        settings(seeds=(0,), validation_seeds=(5,), test_seeds=(6,), finalists=0)
    with pytest.raises(ValueError, match="--holdout-seeds must not repeat training seeds: \\[0\\]"):
        search_space.Settings(seeds=(0,), holdout_seeds=(0, 9))  # pareto: the front's seeds apart instead
    assert search_space.Settings(objective="constrained", seeds=(0,), holdout_seeds=(0,), test_seeds=(1,))


TINY = ("--physics", "n_units=3", "search", "--objective", "constrained", "--seeds", "0,1", "--validation-seeds",
        "5,6", "--test-seeds", "7-9", "--intervals", "3", "--report-intervals", "3", "--finalists", "2",
        "--workers", "2")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    out = tmp_path_factory.mktemp("constrained") / "out"
    result = selfex(*TINY, "--trials", "3", "--out", str(out), cache=cache)
    assert result.returncode == 0, result.stderr
    return out, cache, result


def test_tiny_constrained_search_picks_on_validation_and_reports_on_test(tiny) -> None:
    out, _, result = tiny
    study = optuna.load_study(study_name="selfex-search-constrained", storage=f"sqlite:///{out / 'study.db'}")
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 3 and all(search_space.CONSTRAINT in t.constraints for t in complete)
    limit = study.user_attrs["settings"]["objective"]["energy_limit"]
    assert limit == pytest.approx(1.02 * 3.0)  # the cheapest 3-unit pattern spends 1 per unit
    best = json.loads((out / "best.json").read_text())
    assert best["search"]["validation_seeds"] == [5, 6] and best["search"]["test_seeds"] == [7, 8, 9]
    assert best["trial"] in [f["trial"] for f in best["finalists"]]
    assert best["test"]["verdict"]["runs"] == {**{f"Type{i}": 3 for i in range(1, 6)}, "SelfEx": 3, "SelfEx-best": 3}
    assert isinstance(read_best_selfex(out / "best.json"), SelfExConfig)  # what --best reads
    lines = (out / "convergence.csv").read_text().splitlines()
    assert len(lines) == 4 and (out / "convergence.png").read_bytes()[:4] == b"\x89PNG"
    assert "pick on validation, report on test" in (out / "search.md").read_text()
    assert "Constrained search" in result.stdout


def test_tiny_constrained_search_resumes_without_rerunning(tiny) -> None:
    out, cache, _ = tiny
    runs = sorted(p.name for p in (out / "runs").iterdir())
    again = selfex(*TINY, "--trials", "3", "--out", str(out), cache=cache)
    assert again.returncode == 0, again.stderr
    assert "0 trials completed now" in again.stdout
    assert sorted(p.name for p in (out / "runs").iterdir()) == runs


@pytest.mark.parametrize("args, message", [
    (("--seeds", "0,1", "--test-seeds", "1-3"), "--seeds and --test-seeds must be apart"),
    (("--validation-seeds", "0-19"), "--validation-seeds and --test-seeds must be apart"),
    (("--start-noise", "2"), "argument --start-noise: must be a number in [0, 1], got 2.0"),
])
def test_bad_constrained_settings_are_refused_before_any_work(tmp_path, args, message) -> None:
    result = selfex("--physics", "n_units=3", "search", "--objective", "constrained", "--trials", "1", *args,
                    "--out", str(tmp_path / "out"), cache=tmp_path / "cache")
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert not (tmp_path / "out").exists()


def test_finalists_skip_trials_whose_runs_repeat_an_earlier_ones() -> None:
    study = optuna.create_study(direction="maximize")
    for energies, delta_s in [([10, 9], [0.2, 0.3]), ([10, 9], [0.2, 0.3]), ([10, 9], [0.2, 0.31])]:
        trial = study.ask()
        trial.set_user_attr("train", {"energy": energies, "avg_delta_s": delta_s, "net_travel": [0.1, 0.1]})
        study.tell(trial, 0.25)
    assert [t.number for t in constrained.distinct(study.trials)] == [0, 2]
