"""``selfex calibrate --space family``: rungs, scores, references, pruning, resuming, the CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import optuna
import pytest

from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.calibration import constants as calibration
from selfex_marl.experiments.calibration import family as physics_family
from selfex_marl.experiments.calibration.constants import PAPER_TARGETS, PHYSICS_ERROR_PENALTY, CalibrationPhysicsError
from selfex_marl.experiments.calibration.constants import run_study, Settings
from selfex_marl.experiments.calibration.family import (
    JOINT_MODELS,
    FamilySettings,
    Rung,
    family_report,
    family_score,
    meets_goal,
    parse_rungs,
    reference_params,
    run_family_study,
    suggest_physics,
)
from selfex_marl.patterns import PATTERN_NAMES

optuna.logging.set_verbosity(optuna.logging.WARNING)

TINY = FamilySettings(rungs=(Rung(1, 2), Rung(2, 3)), seed=3, startup_trials=4)


def _fake_measure(physics, intervals, condition=None, seed=0, names=PATTERN_NAMES):
    """avgΔS as Table 2's times force_scale / 20, so a trial's score is a known function of it."""
    return {name: PAPER_TARGETS[name] * physics.force_scale / 20 for name in names}


@pytest.fixture
def fake(monkeypatch):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)


# -- rungs and settings -------------------------------------------------------------------

def test_parse_rungs_reads_starts_by_intervals():
    assert parse_rungs("1x8,3x25,5x50") == physics_family.DEFAULT_RUNGS
    assert parse_rungs(" 2x4 ") == (Rung(2, 4),)
    assert str(Rung(3, 25)) == "3x25"


@pytest.mark.parametrize("text", ["", "8", "1x", "ax3", "1x8;3x25", "0x3", "1x-2"])
def test_parse_rungs_refuses_other_forms(text):
    with pytest.raises(ValueError, match="1x8,3x25,5x50"):
        parse_rungs(text)


def test_parse_rungs_refuses_a_falling_rung():
    with pytest.raises(ValueError, match="at least the starts and intervals"):
        parse_rungs("3x25,1x50")
    with pytest.raises(ValueError, match="at least the starts and intervals"):
        parse_rungs("3x25,3x8")


@pytest.mark.parametrize("bad, field", [({"rungs": ()}, "rungs"), ({"seed": -1}, "seed"), ({"seed": True}, "seed"),
                                        ({"keep_percentile": 0}, "keep_percentile"),
                                        ({"keep_percentile": 101}, "keep_percentile"),
                                        ({"startup_trials": -1}, "startup_trials")])
def test_settings_out_of_range_are_named(bad, field):
    with pytest.raises(ValueError, match=field):
        FamilySettings(**bad)


def test_a_rung_refuses_a_non_integer():
    with pytest.raises(ValueError, match="intervals"):
        Rung(1, 2.5)
    with pytest.raises(ValueError, match="conditions"):
        Rung(True, 2)


# -- the score, by hand -------------------------------------------------------------------

def _summary(log_errors, tau, max_relative_error=0.1):
    return {"patterns": {f"p{i}": {"log_error": e} for i, e in enumerate(log_errors)},
            "kendall_tau": tau, "max_relative_error": max_relative_error}


def test_family_score_hand_values():
    # worst |ln| 0.3 plus 0.25 * (1 - 0.6)
    assert family_score(_summary([0.1, 0.3, 0.0], 0.6)) == pytest.approx(0.3 + 0.1)
    # the paper's order turned round costs half a log unit
    assert family_score(_summary([0.0], -1.0)) == pytest.approx(0.5)
    # no ranking (every pattern alike) counts as tau 0
    assert family_score(_summary([math.log(2)], None)) == pytest.approx(math.log(2) + 0.25)


def test_meets_goal_needs_both_fit_and_order():
    assert meets_goal(_summary([0.1], 0.6, max_relative_error=0.2))
    assert not meets_goal(_summary([0.1], 0.6, max_relative_error=0.21))
    assert not meets_goal(_summary([0.1], 0.59, max_relative_error=0.1))
    assert not meets_goal(_summary([0.1], None, max_relative_error=0.0))


# -- the space ----------------------------------------------------------------------------

@pytest.mark.parametrize("model", list(JOINT_MODELS))
def test_each_joint_model_of_the_base_is_its_own_reference(model):
    physics = replace(CreatureConfig(), **JOINT_MODELS[model])
    params = reference_params(physics)
    assert params is not None and params["joint_model"] == model
    study = optuna.create_study()
    study.enqueue_trial(params)
    assert suggest_physics(study.ask(), CreatureConfig()) == physics


def test_a_physics_outside_the_family_has_no_reference():
    with pytest.warns(UserWarning, match="out of range"):  # optuna takes it, the search does not
        assert reference_params(CreatureConfig(force_scale=1000.0)) is None
    assert reference_params(CreatureConfig(timestep=0.004)) is None  # not one of the time steps
    assert reference_params(CreatureConfig(floor_solimp=(0.9, 0.95, 0.002, 0.5, 2.0))) is None  # another width


def test_conditional_dimensions_are_asked_only_where_they_act():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(60):
        trial = study.ask()
        physics = suggest_physics(trial, CreatureConfig())
        params = trial.params
        assert ("bend_limit" in params) == (physics.bend_limit is not None)
        if params["joint_model"] == "twist":
            assert "bend_limited" not in params and physics.bend_limit is None
        assert ("impratio" in params) == (params["cone"] == "elliptic")
        assert ("joint_stiffness" in params) == params["spring"] == (physics.joint_stiffness > 0)
        assert ("scale_friction" in params) == params["scales"]
        assert set(params) <= set(physics_family.FAMILY_SPACE)
        for side in ("floor", "cube"):  # a contact's time constant is 2 to 20 steps: never stiffened by MuJoCo
            assert 2 * physics.timestep <= getattr(physics, f"{side}_solref")[0] <= 20 * physics.timestep + 1e-12
        study.tell(trial, 0.0)


# -- the study ----------------------------------------------------------------------------

def test_a_fresh_study_starts_from_the_base_with_each_joint_model(fake):
    study = run_family_study(6, None, CreatureConfig(), TINY)
    assert [t.params["joint_model"] for t in study.trials[:4]] == list(JOINT_MODELS)
    assert all(t.user_attrs["reference"].startswith("base config") for t in study.trials[:4])
    first = study.trials[0]
    # the base's force_scale (21.2) scores |ln(21.2 / 20)| and the paper's order
    assert first.value == pytest.approx(math.log(CreatureConfig().force_scale / 20))
    assert set(first.user_attrs) >= {"rung0", "rung1", "physics", "seconds"}
    assert first.user_attrs["physics"]["joint"] == "ball"


def test_the_study_is_seeded(fake):
    first = run_family_study(8, None, CreatureConfig(), TINY)
    again = run_family_study(8, None, CreatureConfig(), TINY)
    assert [t.params for t in first.trials] == [t.params for t in again.trials]


def test_weak_trials_are_pruned_after_the_first_rung(fake):
    settings = FamilySettings(rungs=(Rung(1, 2), Rung(1, 3)), seed=0, startup_trials=4, keep_percentile=25.0)
    study = run_family_study(40, None, CreatureConfig(), settings)
    pruned = [t for t in study.trials if t.state == optuna.trial.TrialState.PRUNED]
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert pruned and complete
    assert all("rung0" in t.user_attrs and "rung1" not in t.user_attrs for t in pruned)
    assert all(t.number >= 4 for t in pruned)  # the startup trials go to the end
    report = family_report(study)
    assert report["pruned"] == len(pruned) and report["complete"] == len(complete)
    best = [value for _, value in report["convergence"]]
    assert best == sorted(best, reverse=True) and best[-1] == pytest.approx(study.best_value)
    assert report["best"]["score"] == pytest.approx(study.best_value)
    assert set(report["best_per_joint"]) <= set(JOINT_MODELS)
    for model, entry in report["best_per_joint"].items():
        assert entry["params"]["joint_model"] == model


def test_a_blow_up_scores_the_penalty_and_is_counted(monkeypatch):
    def blow_up(physics, intervals, condition=None, seed=0, names=PATTERN_NAMES):
        raise CalibrationPhysicsError("Type3: physics blow-up")

    monkeypatch.setattr(calibration, "measure_patterns", blow_up)
    study = run_family_study(2, None, CreatureConfig(), TINY)
    finished = [t for t in study.trials if t.state.is_finished()]  # two references still wait
    assert [t.value for t in finished] == [PHYSICS_ERROR_PENALTY] * 2
    assert "Type3" in finished[0].user_attrs["physics_error"]
    report = family_report(study)
    assert report["physics_errors"] == 2 and report["best"] is None and report["complete"] == 0


def test_resuming_goes_on_and_remeasures_a_lost_reference(fake, tmp_path):
    storage = f"sqlite:///{tmp_path / 'family.db'}"
    study = run_family_study(0, storage, CreatureConfig(), TINY)
    killed = study.ask()  # a process killed while it measured the ball reference
    assert suggest_physics(killed, CreatureConfig()) == CreatureConfig()
    study = run_family_study(0, storage, CreatureConfig(), TINY, holds_lock=True)
    states = [t.state for t in study.trials]
    assert states[0] == optuna.trial.TrialState.FAIL
    waiting = [t for t in study.trials if t.state == optuna.trial.TrialState.WAITING]
    assert sorted(t.user_attrs["reference"] for t in waiting) == sorted(
        f"base config, {m} joint" for m in JOINT_MODELS)
    study = run_family_study(5, storage, CreatureConfig(), TINY, holds_lock=True)
    finished = [t for t in study.trials if t.state.is_finished() and t.state != optuna.trial.TrialState.FAIL]
    assert len(finished) == 5  # scored or pruned
    assert {t.user_attrs.get("reference") for t in finished} >= {f"base config, {m} joint" for m in JOINT_MODELS}


def test_resuming_with_other_settings_is_refused(fake, tmp_path):
    storage = f"sqlite:///{tmp_path / 'family.db'}"
    run_family_study(1, storage, CreatureConfig(), TINY)
    with pytest.raises(ValueError, match="rungs"):
        run_family_study(1, storage, CreatureConfig(), replace(TINY, rungs=(Rung(1, 2),)))
    with pytest.raises(ValueError, match="config"):
        run_family_study(1, storage, CreatureConfig(n_units=5), TINY)
    # a trial's own fields are the search's, so a base differing only there resumes
    run_family_study(1, storage, CreatureConfig(force_scale=15.0, joint="twist"), TINY)


def test_a_constants_study_is_not_resumed_as_a_family_one(tmp_path, monkeypatch):
    monkeypatch.setattr(calibration, "measure_patterns", lambda *a, **k: dict(PAPER_TARGETS))
    storage = f"sqlite:///{tmp_path / 'mixed.db'}"
    run_study(1, storage, CreatureConfig(), Settings(intervals=1, seed=0), study_name="s")
    with pytest.raises(ValueError, match="not a family search"):
        run_family_study(1, storage, CreatureConfig(), TINY, study_name="s")


def test_a_negative_trial_count_is_refused():
    with pytest.raises(ValueError, match="trials"):
        run_family_study(-1, None, CreatureConfig(), TINY)


# -- end to end, on the real physics ------------------------------------------------------

def _selfex(*args: str) -> subprocess.CompletedProcess:
    script = Path(sys.executable).with_name("selfex")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "selfex_marl.cli"]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=300)


def test_cli_family_end_to_end(tmp_path):
    storage = f"sqlite:///{tmp_path / 'family.db'}"
    out = tmp_path / "family.json"
    args = ["--physics", "n_units=4", "calibrate", "--space", "family", "--trials", "2", "--rungs", "1x1,1x2",
            "--storage", storage, "--json", str(out)]
    result = _selfex(*args)
    assert result.returncode == 0, result.stderr
    assert "trial 0 (ball" in result.stdout and "trial 1 (twist" in result.stdout
    report = json.loads(out.read_text())
    assert report["trials"] == 2 and report["settings"]["rungs"] == ["1x1", "1x2"]
    assert set(report["best_per_joint"]) == {"ball", "twist"}
    for name in PATTERN_NAMES:
        assert set(report["best"]["patterns"][name]) >= {"mean", "target", "relative_error"}
    assert "best per joint model" in result.stdout and "| ball |" in result.stdout
    evaluate = result.stdout.split("score it on 20 starts the search never saw:\n", 1)[1].split("\n", 1)[0].split()
    assert evaluate[0] == "selfex" and "--evaluate" in evaluate and "--drawn-starts" in evaluate
    # the report alone (no trial) reads the stored study
    again = _selfex("--physics", "n_units=4", "calibrate", "--space", "family", "--trials", "0",
                    "--rungs", "1x1,1x2", "--storage", storage)
    assert again.returncode == 0, again.stderr
    assert "2 trials" in again.stdout


def test_cli_refuses_bad_family_options(tmp_path):
    result = _selfex("calibrate", "--space", "family", "--trials", "1", "--rungs", "3x8,1x8")
    assert result.returncode == 2 and "--rungs" in result.stderr
    result = _selfex("calibrate", "--space", "family", "--evaluate")
    assert result.returncode != 0 and "--space family is for --trials" in result.stderr


def test_a_config_field_added_since_the_study_began_resumes_at_its_default(fake, tmp_path):
    storage = f"sqlite:///{tmp_path / 'family.db'}"
    study = run_family_study(1, storage, CreatureConfig(), TINY)
    settings = study.user_attrs["settings"]
    del settings["config"]["observe_neighbours"]  # as if the field were added after the study began
    study.set_user_attr("settings", settings)
    assert len(run_family_study(1, storage, CreatureConfig(), TINY).trials) >= 2
    with pytest.raises(ValueError, match="config"):
        run_family_study(1, storage, CreatureConfig(observe_neighbours=1), TINY)


def test_settings_changes_by_hand():
    from selfex_marl.config import settings_changes

    config = {"n_units": 10, "reward": "paper"}
    assert settings_changes({"seed": 0, "config": config}, {"seed": 0, "config": config}) == []
    assert settings_changes({"seed": 0, "config": config}, {"seed": 1, "config": config}) == ["seed"]
    assert settings_changes({"config": config}, {"config": {**config, "observe_neighbours": 0}}) == []  # new, default
    assert settings_changes({"config": config}, {"config": {**config, "no_such_field": 0}}) == ["config"]
    assert settings_changes({"config": config}, {"config": {**config, "observe_neighbours": 2}}) == ["config"]
    assert settings_changes({"config": config}, {"config": {"n_units": 10}}) == ["config"]  # a field gone
    assert settings_changes({"config": config}, {"config": {**config, "n_units": 5}}) == ["config"]
    assert settings_changes({"rungs": ["1x1"]}, {}) == ["rungs"]


def test_a_search_inside_one_joint_model_samples_only_it(fake, tmp_path):
    storage = f"sqlite:///{tmp_path / 'family.db'}"
    twist = replace(TINY, joints=("twist",))
    study = run_family_study(8, storage, CreatureConfig(), twist, study_name="twist")
    assert {t.params["joint_model"] for t in study.trials} == {"twist"}
    assert study.trials[0].user_attrs["reference"] == "base config, twist joint"
    assert study.user_attrs["settings"]["joints"] == ["twist"]
    with pytest.raises(ValueError, match="joints"):
        run_family_study(1, storage, CreatureConfig(), TINY, study_name="twist")
    # the default (every joint model) stores no joints entry, as studies made before the option
    assert "joints" not in run_family_study(0, storage, CreatureConfig(), TINY).user_attrs["settings"]


@pytest.mark.parametrize("joints", [(), ("hinge",), ("ball", "ball")])
def test_bad_joint_lists_are_refused(joints):
    with pytest.raises(ValueError, match="joints"):
        FamilySettings(joints=joints)


def test_cli_refuses_bad_joints():
    result = _selfex("calibrate", "--space", "family", "--trials", "1", "--joints", "ball,hinge")
    assert result.returncode == 2 and "--joints" in result.stderr and "hinge" in result.stderr
    result = _selfex("calibrate", "--trials", "1", "--joints", "ball")
    assert result.returncode != 0 and "--joints needs --space family" in result.stderr
