"""The calibration objective, the resumable optuna study, and ``selfex calibrate`` end to end."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import optuna
import pytest

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.starts import CUBE_YAW_JITTER, SHIFT_JITTER, YAW_JITTER
from selfex_marl.experiments.calibration import constants as calibration
from selfex_marl.experiments.calibration import report as calibration_report
from selfex_marl.experiments.calibration.constants import (
    PAPER_TARGETS,
    PHYSICS_ERROR_PENALTY,
    SEARCH_SPACE,
    CalibrationPhysicsError,
    calibration_error,
    relative_errors,
    Settings,
    run_study,
)
from selfex_marl.experiments.calibration.report import physics_flags, reproduce_command
from selfex_marl.experiments.common.paper import TABLE_2
from selfex_marl.patterns import PATTERN_NAMES

optuna.logging.set_verbosity(optuna.logging.WARNING)


# -- the objective, by hand ---------------------------------------------------------------

def test_targets_are_table_2_pattern_rows():
    assert PAPER_TARGETS == {name: TABLE_2[name]["avg_delta_s"] for name in PATTERN_NAMES}
    assert PAPER_TARGETS["Type4"] == 0.33 and "SelfEx" not in PAPER_TARGETS


def test_error_is_zero_on_a_match():
    assert calibration_error(PAPER_TARGETS, PAPER_TARGETS) == 0.0
    assert calibration_error({"a": 0.0}, {"a": 0.0}) == 0.0  # both at the floor


def test_error_hand_values():
    targets = {"a": 1.0, "b": 2.0}
    # a is e times too mobile: (ln e)^2 = 1; b matches: mean (1 + 0) / 2
    assert calibration_error({"a": math.e, "b": 2.0}, targets) == pytest.approx(0.5)
    # b is e^2 times too still: (ln e^-2)^2 = 4; mean (0 + 4) / 2
    assert calibration_error({"a": 1.0, "b": 2.0 / math.e**2}, targets) == pytest.approx(2.0)
    # a creature that does not move counts as the floor: (ln(0.01 / 1))^2 / 2
    assert calibration_error({"a": 0.0, "b": 2.0}, targets, floor=0.01) == pytest.approx(math.log(0.01) ** 2 / 2)
    # extra measured patterns are ignored
    assert calibration_error({"a": 1.0, "b": 2.0, "c": 9.0}, targets) == 0.0


def test_error_is_symmetric_in_factor_and_monotone():
    targets = {"a": 0.25}
    factors = [1.0, 1.1, 1.5, 2.0, 4.0, 10.0]
    over = [calibration_error({"a": 0.25 * k}, targets) for k in factors]
    under = [calibration_error({"a": 0.25 / k}, targets) for k in factors]
    assert over == pytest.approx(under)
    assert all(x < y for x, y in zip(over, over[1:]))


def test_error_refuses_missing_or_bad_values():
    with pytest.raises(ValueError, match="Type3"):
        calibration_error({"Type1": 0.2}, {"Type1": 0.2, "Type3": 0.2})
    with pytest.raises(ValueError, match="finite"):
        calibration_error({"a": float("nan")}, {"a": 0.2})
    with pytest.raises(ValueError, match="no targets"):
        calibration_error({}, {})


def test_relative_errors_hand_values():
    errors = relative_errors({"a": 0.3, "b": 0.15}, {"a": 0.25, "b": 0.2})
    assert errors == pytest.approx({"a": 0.2, "b": -0.25})
    with pytest.raises(ValueError, match="b"):
        relative_errors({"a": 0.3}, {"a": 0.25, "b": 0.2})


def test_search_space_fields_exist_and_mass_is_not_searched():
    names = {r.name for r in SEARCH_SPACE}
    assert names <= set(CreatureConfig.__dataclass_fields__)
    assert "cube_mass" not in names and "timestep" not in names
    assert all(r.low < r.high for r in SEARCH_SPACE)


def test_physics_flags_reproduce_the_values():
    flags = physics_flags({"force_scale": 9.5, "friction": 1.0})
    assert flags == "--physics force_scale=9.5 --physics friction=1.0"


def test_reproduce_command_carries_everything_the_score_depends_on():
    fixed = {k: v for k, v in asdict(CreatureConfig()).items() if k not in {r.name for r in SEARCH_SPACE}}
    report = {"params": {"force_scale": 9.5},
              "settings": {"intervals": 7, "seed": 2, "conditions": 3, "config": {**fixed, "n_units": 5}}}
    assert reproduce_command(report) == ("selfex --physics n_units=5 --physics force_scale=9.5 calibrate --evaluate "
                                         "--intervals 7 --conditions 3 --seed 2")


# -- the study, with a fast stand-in for the physics --------------------------------------

def _fake_measure(config, intervals, condition=None, seed=0):
    """A smooth stand-in: every pattern moves in proportion to force over friction."""
    value = 0.05 * config.force_scale / config.friction / (1 + 0.01 * config.joint_damping)
    return {name: value for name in PATTERN_NAMES}


def test_study_is_seeded_and_resumes_without_replaying(monkeypatch, tmp_path):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)
    first = run_study(12, None, CreatureConfig(), Settings(intervals=3, seed=7), study_name="s")
    again = run_study(12, None, CreatureConfig(), Settings(intervals=3, seed=7), study_name="s")
    assert [t.params for t in first.trials] == [t.params for t in again.trials]

    storage = f"sqlite:///{tmp_path / 'fake.db'}"
    base = CreatureConfig(force_scale=14.0, friction=1.0, floor_friction=1.2, joint_damping=0.5, viscosity=0.5)
    run_study(6, storage, base, Settings(intervals=3, seed=7), study_name="s")
    resumed = run_study(6, storage, base, Settings(intervals=3, seed=7), study_name="s")
    assert len(resumed.trials) == 12
    params = [tuple(sorted(t.params.items())) for t in resumed.trials]
    assert len(set(params)) == 12  # the second call did not replay the first one's points
    # the first trial of a fresh study is the base config's own constants, as a reference
    assert resumed.trials[0].params == {
        "force_scale": 14.0,
        "friction": 1.0, "floor_friction": base.floor_friction, "joint_damping": 0.5, "viscosity": 0.5,
    }


def test_base_constants_outside_the_space_are_not_enqueued(monkeypatch):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)
    base = CreatureConfig(force_scale=1000.0)
    study = run_study(1, None, base, Settings(intervals=3, seed=0), study_name="s")
    assert study.trials[0].params["force_scale"] != 1000.0


def test_a_physics_blow_up_is_a_penalty_not_a_crash(monkeypatch):
    def blow_up(config, intervals, condition=None, seed=0):
        raise CalibrationPhysicsError("Type5: physics blow-up")

    monkeypatch.setattr(calibration, "measure_patterns", blow_up)
    study = run_study(2, None, CreatureConfig(), Settings(intervals=3, seed=0), study_name="s")
    assert [t.value for t in study.trials] == [PHYSICS_ERROR_PENALTY] * 2
    assert "Type5" in study.trials[0].user_attrs["physics_error"]
    with pytest.raises(ValueError, match="no completed trial"):
        calibration_report.best_report(study)


def test_settings_out_of_range_are_named():
    for bad in ({"intervals": 0}, {"conditions": 0}, {"seed": -1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            Settings(**bad)


def test_resuming_with_other_settings_is_refused(monkeypatch, tmp_path):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)
    storage = f"sqlite:///{tmp_path / 'settings.db'}"
    run_study(1, storage, CreatureConfig(), Settings(intervals=3, seed=0), study_name="s")
    with pytest.raises(ValueError, match="intervals"):
        run_study(1, storage, CreatureConfig(), Settings(intervals=4, seed=0), study_name="s")
    with pytest.raises(ValueError, match="config"):
        run_study(1, storage, CreatureConfig(n_units=5), Settings(intervals=3, seed=0), study_name="s")


# -- the real physics, on a toy budget ----------------------------------------------------

def test_run_study_on_the_real_physics_resumes(tmp_path):
    storage = f"sqlite:///{tmp_path / 'calibration.db'}"
    study = run_study(2, storage, CreatureConfig(), Settings(intervals=2, seed=0), study_name="toy")
    assert len(study.trials) == 2
    study = run_study(1, storage, CreatureConfig(), Settings(intervals=2, seed=0), study_name="toy")
    assert len(study.trials) == 3
    report = calibration_report.best_report(study)
    assert set(report["patterns"]) == set(PATTERN_NAMES)
    per_condition = report["per_condition"]
    assert len(per_condition) == calibration.DEFAULT_CONDITIONS
    assert report["error"] == pytest.approx(
        sum(calibration_error(m, PAPER_TARGETS) for m in per_condition) / len(per_condition))
    assert report["error"] == pytest.approx(study.best_value)


def _selfex(*args: str) -> subprocess.CompletedProcess:
    script = Path(sys.executable).with_name("selfex")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "selfex_marl.cli"]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=120)


def test_cli_end_to_end(tmp_path):
    database = tmp_path / "nested" / "cal.db"
    out = tmp_path / "best.json"
    args = ["calibrate", "--trials", "1", "--intervals", "1", "--storage", f"sqlite:///{database}",
            "--json", str(out)]
    result = _selfex(*args)
    assert result.returncode == 0, result.stderr
    assert database.exists()
    report = json.loads(out.read_text())
    assert set(report["params"]) == {r.name for r in SEARCH_SPACE}
    assert report["trials"] == 1
    for name in PATTERN_NAMES:
        assert f"| {name} |" in result.stdout
    assert physics_flags(report["params"]) in result.stdout
    command = result.stdout.split("reproduce with:\n", 1)[1].split("\n", 1)[0].split()
    assert command[0] == "selfex"
    assert command[-8:] == ["calibrate", "--evaluate", "--intervals", "1", "--conditions", "3", "--seed", "0"]
    again = _selfex(*command[1:])  # the printed line gives the best trial's numbers again
    assert again.returncode == 0, again.stderr
    for name in PATTERN_NAMES:
        mean = f"{report['patterns'][name]['mean']:.3f}"
        assert f"| {name} | {mean} [" in result.stdout  # the mean, then its interval over the starts
        row = next(line for line in again.stdout.splitlines() if line.startswith(f"| {name} |"))
        assert row.split("|")[2].split()[0] == mean
    # the same storage resumes the study
    result = _selfex(*args)
    assert result.returncode == 0, result.stderr
    assert json.loads(out.read_text())["trials"] == 2


def test_cli_refuses_an_unwritable_storage_before_running(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = _selfex("calibrate", "--trials", "5", "--storage", f"sqlite:///{blocker / 'cal.db'}")
    assert result.returncode == 2
    assert "--storage" in result.stderr and "cannot be written" in result.stderr
    assert "trial 0" not in result.stdout


def test_measure_over_on_an_executor_gives_the_same_values() -> None:
    from selfex_marl.runtime.executor import LocalExecutor

    config = CreatureConfig(n_units=4)
    starts = calibration.start_conditions(2, seed=0, n_units=4)
    with LocalExecutor(2) as executor:
        assert calibration.measure_over(config, 2, starts, executor=executor) == calibration.measure_over(
            config, 2, starts)


# -- robust scoring: starts, ranking, evaluation --------------------------------------------

def test_start_conditions_are_the_plain_start_then_small_seeded_jitters():
    starts = calibration.start_conditions(4, seed=3, n_units=10)
    assert starts[0].is_plain and not any(s.is_plain for s in starts[1:])
    assert starts == calibration.start_conditions(4, seed=3, n_units=10)
    assert starts[1:] != calibration.start_conditions(4, seed=4, n_units=10)[1:]
    for s in starts[1:]:
        assert abs(s.yaw) <= YAW_JITTER
        assert max(map(abs, s.shift)) <= SHIFT_JITTER
        assert len(s.cube_yaws) == 10 and max(map(abs, s.cube_yaws)) <= CUBE_YAW_JITTER
    with pytest.raises(ValueError, match="count"):
        calibration.start_conditions(0, seed=0, n_units=10)


def test_the_plain_start_measures_what_baselines_measures():
    config = CreatureConfig(n_units=4)
    measured = calibration.measure_patterns(config, 2)
    from selfex_marl.experiments.baselines import run_pattern
    from dataclasses import replace
    for name in ("Type1", "Type5"):
        assert measured[name] == run_pattern(name, replace(config, max_intervals=2)).summary()["avg_delta_s"]


def test_evaluate_reports_the_sensitivity_of_each_constant(monkeypatch):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)
    base = CreatureConfig(force_scale=10.0, friction=1.0)
    report = calibration.evaluate(base, Settings(intervals=3, conditions=2), sensitivity=0.05)
    assert set(report["sensitivity"]) == {r.name for r in SEARCH_SPACE}
    fake = _fake_measure(base, 3)["Type1"]
    assert report["patterns"]["Type1"]["mean"] == pytest.approx(fake)
    up = report["sensitivity"]["force_scale"]["+"]["patterns"]["Type1"]["mean"]
    assert up == pytest.approx(fake * 1.05)  # the stand-in is proportional to the force
    assert "force_scale +5%" in calibration_report.format_evaluation(report)
    with pytest.raises(ValueError, match="sensitivity"):
        calibration.evaluate(base, Settings(intervals=3, conditions=1), sensitivity=1.5)


def test_cli_evaluate_end_to_end(tmp_path):
    out = tmp_path / "eval.json"
    result = _selfex("--physics", "n_units=3", "calibrate", "--evaluate", "--intervals", "1", "--conditions", "2",
                     "--json", str(out))
    assert result.returncode == 0, result.stderr
    report = json.loads(out.read_text())
    assert len(report["per_condition"]) == 2 and "kendall_tau" in report
    assert "Kendall τ" in result.stdout
    result = _selfex("calibrate", "--trials", "1", "--sensitivity", "0.05")
    assert result.returncode != 0 and "--evaluate" in result.stderr


def test_evaluate_varies_only_the_named_constants(monkeypatch):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)
    report = calibration.evaluate(CreatureConfig(), Settings(intervals=3, conditions=1), sensitivity=0.05,
                                  vary=["viscosity"])
    assert set(report["sensitivity"]) == {"viscosity"}
    with pytest.raises(ValueError, match="cube_mass"):
        calibration.evaluate(CreatureConfig(), Settings(intervals=3, conditions=1), sensitivity=0.05,
                             vary=["cube_mass"])


def test_the_reward_field_does_not_block_resuming(monkeypatch, tmp_path):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)
    storage = f"sqlite:///{tmp_path / 'reward.db'}"
    run_study(1, storage, CreatureConfig(), Settings(intervals=3, conditions=1, seed=0), study_name="s")
    # the reward does not change avgΔS
    study = run_study(1, storage, CreatureConfig(reward="planar"), Settings(intervals=3, conditions=1, seed=0),
                      study_name="s")
    assert len(study.trials) == 2
    with pytest.raises(ValueError, match="conditions"):
        run_study(1, storage, CreatureConfig(), Settings(intervals=3, conditions=2, seed=0), study_name="s")


# -- the Bullet engine's calibration ---------------------------------------------------------

def test_a_bullet_calibration_searches_bullets_knobs_and_the_friction_condim_turns_on():
    base = {r.name for r in calibration.SEARCH_SPACE}
    assert {r.name for r in calibration.search_space(CreatureConfig())} == base
    plain = {r.name for r in calibration.search_space(CreatureConfig(engine="bullet"))}
    assert plain == base | {"bullet_restitution", "bullet_linear_damping", "bullet_angular_damping",
                            "bullet_solver_iterations", "timestep"}
    rolling = {r.name for r in calibration.search_space(CreatureConfig(engine="bullet", condim=6))}
    assert rolling == plain | {"torsional_friction", "rolling_friction"}


def test_a_bullet_study_runs_its_reference_first_and_resumes(monkeypatch, tmp_path):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)
    storage = f"sqlite:///{tmp_path / 'bullet.db'}"
    physics = CreatureConfig(engine="bullet")
    run_study(3, storage, physics, Settings(intervals=3, seed=1), study_name="b")
    study = run_study(3, storage, physics, Settings(intervals=3, seed=1), study_name="b")
    assert len(study.trials) == 6
    assert study.trials[0].params["bullet_solver_iterations"] == 50 and study.trials[0].params["timestep"] == 0.005
    assert all(t.params["timestep"] in (0.005, 0.01, 0.02) for t in study.trials)
    with pytest.raises(ValueError, match="config"):  # a MuJoCo study is not resumed as a Bullet one
        run_study(1, storage, CreatureConfig(), Settings(intervals=3, seed=1), study_name="b")


def test_a_bullet_evaluation_varies_only_the_continuous_fields(monkeypatch):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)
    report = calibration.evaluate(CreatureConfig(engine="bullet"), Settings(intervals=3, conditions=1), sensitivity=0.1)
    assert report["params"]["bullet_solver_iterations"] == 50
    assert "timestep" not in report["sensitivity"] and "bullet_restitution" in report["sensitivity"]
