"""What a hostile or careless user did to search, calibrate, walls, fixed-mix and run, and what they get now."""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import optuna
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.cli import main
from tests.cli.conftest import refused
from selfex_marl.cli.arguments import read_best_selfex
from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.experiments.search import study as search
from selfex_marl.experiments.search import space as search_space
from selfex_marl.experiments.fixed_mix import study as fixed_mix
from selfex_marl.experiments.calibration.constants import Settings, run_study
from selfex_marl.runtime.pre_experiment import PreExperimentConfig, cache_key, run_pre_experiment
from selfex_marl.runtime import executor as executors
from selfex_marl.runtime.io import exclusive_lock

SMALL = ("--physics", "n_units=3")
JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=5),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                    max_leaves=12)
"""Any JSON value (and NaN, which Python's json reads and writes)."""




def search_argv(out: Path, *extra: str) -> list[str]:
    return [*SMALL, "search", "--trials", "1", "--seeds", "0", "--holdout-seeds", "1", "--intervals", "1",
            "--workers", "1", "--out", str(out), *extra]


def settings_of(physics: CreatureConfig = CreatureConfig(n_units=3)) -> search_space.Runs:
    return search_space.Runs(physics, (0,), (1,), 1, "key", "code")


# row: --storage nonsense://x, a truncated or random-bytes sqlite file (search as calibrate)
@pytest.mark.parametrize("contents", [None, b"SQLite format 3\x00" + b"\x01" * 50, bytes(range(256)) * 4])
def test_search_refuses_a_bad_storage_like_calibrate(tmp_path, capsys, no_pre_experiment, contents):
    url = "nonsense://x"
    if contents is not None:
        (tmp_path / "broken.db").write_bytes(contents)
        url = f"sqlite:///{tmp_path / 'broken.db'}"
    assert f"--storage {url!r} cannot be opened" in refused(capsys, *search_argv(tmp_path / "out", "--storage", url))


# row: a foreign study named selfex-search; a study whose settings attribute is a string
def test_a_study_of_another_shape_is_refused_before_any_trial():
    storage = optuna.storages.InMemoryStorage()
    optuna.create_study(storage=storage, study_name=search_space.STUDY_NAME, direction="minimize")
    with pytest.raises(ValueError, match=r"is not a search \(its objectives are \['minimize'\]\)"):
        search.open_study(storage, settings_of(), 0)
    assert optuna.load_study(study_name=search_space.STUDY_NAME, storage=storage).trials == []


def test_a_told_value_optuna_refuses_fails_the_trial():
    """Should a study change shape under a running search, its trials count as failed, so it stops."""
    study = optuna.create_study(directions=["minimize", "maximize"])
    trial = study.ask()
    entry = search._Trial(trial, SelfExConfig(), [(SimpleNamespace(seed=0), None)])
    entry.records[0] = {"spec": {"seed": 0}, "unit_xz": [[[0.0, 0.0]], [[0.1, 0.0]], [[0.2, 0.0]]],
                        "result": {"energy": 1.0, "avg_delta_s": 0.1, "intervals": 1, "failure": None,
                                   "physics_error": None}}
    study.tell = lambda *args, **kwargs: optuna.study.Study.tell(study, trial, [1.0])  # one value of two
    with pytest.warns(UserWarning, match="did not match the number of the objectives"):
        assert search._tell(study, settings_of(), entry) is False


@settings(max_examples=60, deadline=None)
@given(stored=JSON)
def test_any_settings_attribute_is_refused_or_matches(stored):
    storage = optuna.storages.InMemoryStorage()
    optuna.create_study(directions=["minimize", "maximize"], study_name=search_space.STUDY_NAME,
                        storage=storage).set_user_attr("settings", stored)
    try:
        opened = search.open_study(storage, settings_of(), 0)
    except ValueError as exc:
        assert "use another --out or --storage" in str(exc)
    else:
        assert opened.user_attrs["settings"] == settings_of().stored()


@settings(max_examples=40, deadline=None)
@given(stored=JSON)
def test_any_calibration_settings_attribute_is_refused_or_matches(stored):
    storage = optuna.storages.InMemoryStorage()
    optuna.create_study(storage=storage, study_name="table2").set_user_attr("settings", stored)
    try:
        run_study(0, storage, CreatureConfig(n_units=3), Settings(intervals=1, conditions=1))
    except ValueError as exc:
        assert "use another --study-name or storage" in str(exc)


def test_calibrate_refuses_a_database_whose_tables_are_not_optunas(tmp_path, capsys):
    import sqlite3

    db = tmp_path / "wrong.db"
    url = f"sqlite:///{db}"
    optuna.storages.RDBStorage(url).engine.dispose()  # optuna's schema, then another studies table
    with sqlite3.connect(db) as connection:
        connection.executescript("pragma foreign_keys = off; drop table studies; create table studies (junk text);")
    line = refused(capsys, "calibrate", "--trials", "1", "--storage", url)
    assert f"--storage {url!r} cannot be opened" in line


# row: search --out s9 --storage sqlite:///s9/best.json
@pytest.mark.parametrize("name", ["best.json", "pareto.csv", "front.png"])
def test_a_storage_on_a_report_file_is_refused(tmp_path, capsys, no_pre_experiment, name):
    out = tmp_path / "s9"
    line = refused(capsys, *search_argv(out, "--storage", f"sqlite:///{out / name}"))
    assert f"--storage and --out's {name} name the same file" in line
    assert not (out / name).exists()


# row: 3 x SIGINT within 0.1 s, then resume
def test_a_requeue_cut_short_and_repeated_asks_each_trial_once():
    study = optuna.create_study(directions=["minimize", "maximize"])
    trial = study.ask()
    params = {p.name: p.suggest(trial) for p in search_space.SPACE}
    tell = study.tell

    def interrupted(*args, **kwargs):  # the second Ctrl-C lands between the enqueue and the tell
        study.tell = tell
        raise KeyboardInterrupt
    study.tell = interrupted
    with pytest.raises(KeyboardInterrupt):
        search.requeue_unfinished(study)
    assert search.requeue_unfinished(study) == 1  # what the resumed search does first
    waiting = [t for t in study.trials if t.state == optuna.trial.TrialState.WAITING]
    assert len(waiting) == 1 and waiting[0].user_attrs[search.REQUEUED_FROM] == trial.number
    assert study.trials[0].state == optuna.trial.TrialState.FAIL
    again = study.ask()
    assert {p.name: p.suggest(again) for p in search_space.SPACE} == params


# row: two search runs on one --out, or on one study
def test_a_second_search_on_one_out_or_one_study_is_refused(tmp_path, capsys, no_pre_experiment):
    out = tmp_path / "out"
    out.mkdir()
    with exclusive_lock(out / ".search.lock", "held by the test"):
        line = refused(capsys, *search_argv(out))
    assert f"--out {str(out)!r} is in use by another process (pid {os.getpid()})" in line
    db = tmp_path / "shared.db"
    with exclusive_lock(tmp_path / f".shared.db.{search_space.STUDY_NAME}.lock", "held by the test"):
        line = refused(capsys, *search_argv(tmp_path / "other", "--storage", f"sqlite:///{db}"))
    assert f"study {search_space.STUDY_NAME!r} in --storage 'sqlite:///{db}' is in use by another process" in line


def test_a_second_calibrate_adding_trials_to_one_study_is_refused(tmp_path, capsys):
    db = tmp_path / "c.db"
    with exclusive_lock(tmp_path / ".c.db.table2.lock", "held by the test"):
        line = refused(capsys, *SMALL, "calibrate", "--trials", "1", "--storage", f"sqlite:///{db}")
    assert "study 'table2' in --storage" in line and "in use by another process" in line


# row: SIGKILL of calibrate mid-trial
def test_a_killed_calibrations_running_trial_is_failed_by_the_next_run_and_not_counted(tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'c.db'}"
    argv = [*SMALL, "calibrate", "--storage", url, "--intervals", "1", "--conditions", "1"]
    assert main([*argv, "--trials", "1"]) == 0
    optuna.load_study(study_name="table2", storage=url).ask()  # what a SIGKILLed run leaves: RUNNING
    capsys.readouterr()
    assert main([*argv, "--trials", "0"]) == 0  # a report only reads ...
    assert "study 'table2': 1 trials" in capsys.readouterr().out  # ... and counts finished trials only
    assert main([*argv, "--trials", "1"]) == 0
    states = [t.state for t in optuna.load_study(study_name="table2", storage=url).trials]
    assert states == [optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL,
                      optuna.trial.TrialState.COMPLETE]


# rows: --ray with Ray not importable; --ray 127.0.0.1:1
def test_ray_not_importable_is_named(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    assert "--ray needs Ray, which is not installed" in refused(capsys, *SMALL, "calibrate", "--evaluate", "--ray")


@pytest.mark.parametrize(("command", "address", "message"), [
    (("calibrate", "--evaluate"), "127.0.0.1:1", "cannot connect (Connection refused)"),
    (("fixed-mix", "--out", "{tmp}/u"), "ray://127.0.0.1:1", "cannot connect (Connection refused)"),
    (("calibrate", "--evaluate"), "nowhere", "expected auto, HOST:PORT or ray://HOST:PORT"),
])
def test_a_ray_address_nobody_answers_at_is_refused_at_once(tmp_path, capsys, no_pre_experiment, command, address,
                                                            message):
    command = tuple(part.format(tmp=tmp_path) for part in command)
    assert message in refused(capsys, *SMALL, *command, "--ray", address)


def test_a_ray_address_that_does_not_accept_in_time_is_refused_after_the_deadline(monkeypatch):
    def silent(address, timeout):
        raise TimeoutError("timed out")
    monkeypatch.setattr(executors.socket, "create_connection", silent)
    with pytest.raises(executors.ExecutorUnavailable, match=r"no answer within 0.2 s"):
        executors.make_executor(1, "10.0.0.1:6379", connect_timeout=0.2)


# row: search --upper-bound typo.json
def test_search_reads_its_upper_bound_before_any_work(tmp_path, capsys, no_pre_experiment):
    line = refused(capsys, *search_argv(tmp_path / "out", "--upper-bound", str(tmp_path / "typo.json")))
    assert f"--upper-bound {str(tmp_path / 'typo.json')!r} cannot be read: No such file" in line
    assert not (tmp_path / "out").exists()


# row: walls --best with an unknown field or no "selfex"; fixed-mix --start with no forces or a NaN
@pytest.mark.parametrize(("best", "message"), [
    ({"selfex": {"k_p": 1.0, "k_typo": 2}}, "unknown SelfEx config field(s) ['k_typo']"),
    ({"train": {}}, 'no "selfex" object'),
    ({"selfex": {"k_p": "fast"}}, "k_p='fast' is invalid"),
    ([1, 2], 'no "selfex" object'),
])
def test_walls_checks_best_before_any_work(tmp_path, capsys, no_pre_experiment, best, message):
    path = tmp_path / "best.json"
    path.write_text(json.dumps(best))
    line = refused(capsys, *SMALL, "walls", "--best", str(path), "--out", str(tmp_path / "w"))
    assert f"--best {str(path)!r}" in line and message in line
    assert not (tmp_path / "w").exists()


def start_file(tmp_path: Path, forces) -> Path:
    path = tmp_path / "upper_bound.json"
    path.write_text(json.dumps({"best": {"energy": 1.0, "avg_delta_s": 0.1, "assignment": None, "forces": forces}}))
    return path


@pytest.mark.parametrize(("forces", "message"), [
    (None, "best forces must be 3 units x 2 phases x 3 finite numbers"),
    ([[[0.0, 0.0, math.nan]] * 2] * 3, "finite numbers"),
    ([[[0.0] * 3] * 2] * 4, "this creature has 3 units"),
])
@pytest.mark.parametrize("command", ["fixed-mix", "upper-bound"])  # and by its earlier name
def test_fixed_mix_checks_start_before_any_work(tmp_path, capsys, forces, message, command):
    path = start_file(tmp_path, forces)
    line = refused(capsys, *SMALL, command, "--mode", "forces", "--start", str(path), "--out", str(tmp_path / "u"))
    assert f"--start {str(path)!r}" in line and message in line
    assert not (tmp_path / "u").exists()
    path.write_text('{"best": {}}')
    assert "no 'energy' in its 'best'" in refused(capsys, *SMALL, command, "--mode", "forces", "--start",
                                                  str(path), "--out", str(tmp_path / "u"))


# row: fixed-mix --starts 3-1, 1,1 or x; --start-noise 2; --min-evaluations above --evaluations; a --start
# that is missing, or free forces in columns mode
@pytest.mark.parametrize(("argv", "message"), [
    (("--starts", "3-1"), "seeds must be distinct ints >= 0, got '3-1'"),
    (("--starts", "1,1"), "seeds must be distinct ints >= 0, got '1,1'"),
    (("--starts", "x"), "expected seeds like 0,1,2 or 10-19, got 'x'"),
    (("--start-noise", "2"), "argument --start-noise: must be a number in [0, 1], got 2.0"),
    (("--evaluations", "5", "--min-evaluations", "6"), "--min-evaluations (6) must be <= --evaluations (5)"),
    (("--start", "{tmp}/nowhere.json"), "--start '{tmp}/nowhere.json' cannot be read: No such file"),
    (("--start", "{tmp}/upper_bound.json"), "its best is free forces, not a mix of Table 1's columns; give --mode forces"),
])
def test_fixed_mix_checks_its_settings_before_any_work(tmp_path, capsys, argv, message):
    start_file(tmp_path, [[[0.5, 0.0, 0.0]] * 2] * 3)  # free forces, no assignment
    argv = [part.format(tmp=tmp_path) for part in argv]
    assert message.format(tmp=tmp_path) in refused(capsys, *SMALL, "fixed-mix", *argv, "--out", str(tmp_path / "u"))
    assert not (tmp_path / "u").exists()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(selfex=JSON)
def test_any_best_json_gives_its_config_or_a_named_refusal(tmp_path, selfex):
    path = tmp_path / "best.json"
    path.write_text(json.dumps({"selfex": selfex}))
    try:
        config = read_best_selfex(path)
    except ValueError as exc:
        assert str(exc).startswith(f"--best {str(path)!r}")
    else:
        assert config == SelfExConfig(**selfex)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(best=st.dictionaries(st.sampled_from(["energy", "avg_delta_s", "assignment", "forces", "other"]), JSON),
       forces=st.one_of(st.none(), st.lists(st.lists(st.lists(st.floats(), min_size=3, max_size=3), min_size=2,
                                                              max_size=2), min_size=2, max_size=4)))
def test_any_upper_bound_json_gives_its_best_or_a_named_refusal(tmp_path, best, forces):
    if forces is not None:
        best = {"energy": 1.0, "avg_delta_s": 0.2, "assignment": None, **best, "forces": forces}
    path = tmp_path / "upper_bound.json"
    path.write_text(json.dumps({"best": best}))
    try:
        read = fixed_mix.read_best(path, 3, "--start")
    except ValueError as exc:
        assert str(exc).startswith(f"--start {str(path)!r}")
    else:
        assert read["forces"].shape == (3, 2, 3) and np.isfinite(read["forces"]).all()
        assert math.isfinite(read["energy"]) and math.isfinite(read["avg_delta_s"])


def test_the_selfex_config_of_a_mapping_names_what_is_wrong():
    assert SelfExConfig.from_dict({"k_p": 2.0}) == SelfExConfig(k_p=2.0)
    with pytest.raises(ConfigError, match=r"unknown SelfEx config field\(s\) \['nope'\]"):
        SelfExConfig.from_dict({"nope": 1})
    with pytest.raises(ConfigError, match="must be a mapping"):
        SelfExConfig.from_dict(["k_p"])


# row: a FIFO at the pre-experiment cache path
def test_a_fifo_at_the_cache_path_is_refused_not_read(tmp_path):
    physics, selfex, settings_ = CreatureConfig(n_units=2), SelfExConfig(), PreExperimentConfig(intervals_per_pattern=1)
    fifo = tmp_path / f"pre_experiment-{cache_key(physics, settings_, selfex)}.npz"
    os.mkfifo(fifo)
    with pytest.raises(OSError, match="is not a regular file; remove it, or choose another folder"):
        run_pre_experiment(physics, selfex, settings_, cache_dir=tmp_path)


# row: --physics t_eval=1e12
def test_an_endless_clock_period_is_refused(capsys, no_pre_experiment):
    line = refused(capsys, "--physics", "n_units=3", "--physics", "t_eval=1e12", "run", "--controller", "Type1")
    assert "t_eval=1000000000000.0 is invalid: must be in [0.001, 3600.0]" in line
