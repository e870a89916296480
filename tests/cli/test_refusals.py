"""Careless or hostile command lines are refused before any work, exit 2, one line naming the problem."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys

import pytest

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.cli.storage import open_storage
from tests.cli.conftest import refused
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.pre_experiment import (
    PhysicsBlowUp,
    PreExperimentConfig,
    run_pre_experiment,
)

SMALL = ("--physics", "n_units=3")




@pytest.mark.parametrize("second", ["--messages", "--rrd"])
def test_two_outputs_on_one_path_are_refused(tmp_path, capsys, no_pre_experiment, second):
    path = tmp_path / "out"
    line = refused(capsys, *SMALL, "run", "--cache-dir", str(tmp_path), "--json", str(path), second, str(path))
    assert f"--json and {second} name the same file" in line
    assert not path.exists()


def test_outputs_naming_one_file_through_a_symlink_or_a_hard_link_are_refused(tmp_path, capsys, no_pre_experiment):
    real = tmp_path / "real.json"
    real.write_text("")
    (tmp_path / "link").symlink_to(real)
    os.link(real, tmp_path / "hard")
    for other in ("link", "hard"):
        line = refused(capsys, *SMALL, "run", "--json", str(real), "--messages", str(tmp_path / other))
        assert "name the same file" in line


def test_calibrate_json_on_its_own_database_is_refused(tmp_path, capsys):
    db = tmp_path / "c.db"
    line = refused(capsys, "calibrate", "--trials", "1", "--storage", f"sqlite:///{db}", "--json", str(db))
    assert "--storage and --json name the same file" in line


@pytest.mark.parametrize(("argv", "message"), [
    (("run", "--seed", "-1"), "argument --seed: must be >= 0"),
    (("run", "--json", ""), "argument --json: must be a path"),
    (("run", "--rrd", " "), "argument --rrd: must be a path"),
    (("baselines", "--seed", "-2"), "argument --seed: must be >= 0"),
    (("calibrate", "--trials", "-1"), "argument --trials: must be >= 0"),
    (("reproduce", "--out", ""), "argument --out: must be a path"),
])
def test_bad_values_are_refused_by_the_parser(capsys, argv, message):
    assert message in refused(capsys, *SMALL, *argv)


def test_seed_minus_one_over_tcp_is_refused_before_any_process_starts(capsys, no_pre_experiment):
    assert "--seed: must be >= 0" in refused(capsys, *SMALL, "run", "--transport", "tcp", "--seed", "-1")


def test_rerun_off_is_refused_before_the_pre_experiment(tmp_path, capsys, monkeypatch, no_pre_experiment):
    monkeypatch.setenv("RERUN", "off")
    line = refused(capsys, *SMALL, "run", "--cache-dir", str(tmp_path / "cache"), "--rrd", str(tmp_path / "r.rrd"))
    assert "RERUN=off" in line
    assert not (tmp_path / "r.rrd").exists()


def test_an_unwritable_cache_folder_is_refused_before_the_pre_experiment(tmp_path, capsys, no_pre_experiment):
    blocker = tmp_path / "file"
    blocker.write_text("x")  # a folder inside a file cannot be made, even by root
    line = refused(capsys, *SMALL, "run", "--cache-dir", str(blocker / "cache"))
    assert "pre-experiment cache" in line and "cannot be written" in line and str(blocker) in line


@pytest.mark.parametrize("transport", ["inprocess", "tcp"])
def test_physics_that_blows_up_in_the_pre_experiment_is_named(tmp_path, capsys, transport):
    line = refused(capsys, *SMALL, "--physics", "force_scale=1e9", "run", "--transport", transport,
                   "--cache-dir", str(tmp_path))
    assert "pre-experiment stopped at pattern Type1" in line and "physics blow-up" in line
    assert "force_scale=1000000000.0" in line and "--physics" in line
    assert list(tmp_path.iterdir()) == []  # nothing cached


def test_a_blow_up_raises_a_value_error_naming_the_physics(tmp_path):
    with pytest.raises(PhysicsBlowUp, match="physics: n_units=2, force_scale=1000000000.0"):
        run_pre_experiment(CreatureConfig(n_units=2, force_scale=1e9), SelfExConfig(n_antibodies=5,
                           antibodies_per_pattern=1), PreExperimentConfig(intervals_per_pattern=2), cache_dir=tmp_path)


def test_calibrate_trials_0_without_a_study_creates_nothing(tmp_path, capsys):
    db = tmp_path / "new.db"
    assert "no such file" in refused(capsys, "calibrate", "--trials", "0", "--storage", f"sqlite:///{db}")
    assert not db.exists()
    sqlite3.connect(db).close()  # an empty database: it exists, holds no study
    line = refused(capsys, "calibrate", "--trials", "0", "--storage", f"sqlite:///{db}", "--study-name", "x")
    assert "holds no study 'x'" in line


@pytest.mark.parametrize("url", ["nonsense://nowhere", "sqlite:///{tmp}/truncated.db", "postgresql://u@/db"])
def test_bad_storage_urls_and_broken_databases_are_named(tmp_path, capsys, url):
    url = url.format(tmp=tmp_path)
    (tmp_path / "truncated.db").write_bytes(b"SQLite format 3\x00" + b"\x01" * 50)
    line = refused(capsys, "calibrate", "--trials", "1", "--storage", url)
    assert f"--storage {url!r} cannot be opened" in line


def test_concurrent_openings_of_a_new_database_all_succeed(tmp_path):
    url = f"sqlite:///{tmp_path / 'race.db'}"
    code = "import sys; from selfex_marl.cli.storage import open_storage; open_storage(sys.argv[1])"
    processes = [subprocess.Popen([sys.executable, "-c", code, url], stderr=subprocess.PIPE, text=True)
                 for _ in range(4)]
    errors = [p.communicate(timeout=120)[1] for p in processes]
    assert [p.returncode for p in processes] == [0] * 4, errors
    assert open_storage(url).get_all_studies() == []


def test_a_second_reproduce_on_one_out_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    code = ("import sys, time; from selfex_marl.runtime.io import exclusive_lock\n"
            "with exclusive_lock(sys.argv[1], 'x'):\n    print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(out / ".reproduce.lock")],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        second = subprocess.run([sys.executable, "-m", "selfex_marl.cli", *SMALL, "reproduce",
                                 "--out", str(out), "--cache-dir", str(tmp_path / "cache")],
                                capture_output=True, text=True, timeout=120)
    finally:
        holder.kill()
        holder.wait()
    assert second.returncode == 2, second.stderr
    assert f"--out {str(out)!r} is in use by another process (pid {holder.pid})" in second.stderr
    assert "Traceback" not in second.stderr and not (tmp_path / "cache").exists()
