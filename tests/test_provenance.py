"""Provenance in results, the numeric versions in cache and run keys, and refusing to mix versions."""

from __future__ import annotations

import json
from dataclasses import replace

import optuna
import pytest

from selfex_marl import provenance
from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.pre_experiment import PreExperimentConfig, cache_key
from selfex_marl.experiments.common.run_store import prepare_out
from selfex_marl.experiments.common.run_store import RunSpec
from selfex_marl.runtime.io import sidecar, write_result, write_with_sidecar
from tests.conftest import pretend


def test_provenance_names_versions_machine_and_config():
    record = provenance.provenance(CreatureConfig())
    assert set(record) >= {"selfex_marl", "git", "python", "mujoco", "numpy", "platform", "cpu", "config_digest"}
    assert record["mujoco"] == provenance.versions()["mujoco"] != "not installed"
    assert record["config_digest"] == provenance.config_digest(CreatureConfig())
    assert record["config_digest"] != provenance.config_digest(CreatureConfig(n_units=5))


def test_results_and_csv_sidecars_carry_provenance(tmp_path):
    write_result(tmp_path / "r.json", {"energy": 1.0}, CreatureConfig())
    assert json.loads((tmp_path / "r.json").read_text())["provenance"]["numpy"] == provenance.versions()["numpy"]
    write_with_sidecar(tmp_path / "t.csv", "a,b\n1,2\n")
    assert sidecar(tmp_path / "t.csv") == tmp_path / "t.provenance.json"
    assert json.loads((tmp_path / "t.provenance.json").read_text())["file"] == "t.csv"


def test_cache_and_run_keys_change_with_the_mujoco_version(monkeypatch):
    physics, settings, selfex = CreatureConfig(), PreExperimentConfig(), SelfExConfig()
    spec = RunSpec("SelfEx", "selfex", 0, 3, "table", physics, selfex, "k")
    before = cache_key(physics, settings, selfex), spec.key
    pretend(monkeypatch, "mujoco")
    after = cache_key(physics, settings, selfex), spec.key
    assert before[0] != after[0] and before[1] != after[1]


def test_a_folder_made_with_other_versions_is_refused_unless_mixing_is_allowed(tmp_path, monkeypatch):
    out = tmp_path / "out"
    prepare_out(out)
    assert json.loads((out / "provenance.json").read_text())["provenance"]["mujoco"] == provenance.versions()["mujoco"]
    prepare_out(out)  # the same versions: resumed
    pretend(monkeypatch, "mujoco")
    with pytest.raises(provenance.VersionMismatch, match=r"mujoco .* \(now 9\.9\.9\).*--allow-version-mix"):
        prepare_out(out)
    prepare_out(out, allow_version_mix=True)


def test_a_folder_with_runs_but_no_versions_is_refused(tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "old.json").write_text("{}")
    with pytest.raises(provenance.VersionMismatch, match="no versions recorded"):
        prepare_out(tmp_path)


def test_a_study_made_with_other_versions_is_refused(monkeypatch):
    study = optuna.create_study()
    provenance.check_study_versions(study, "the study")
    assert study.user_attrs["provenance"]["mujoco"] == provenance.versions()["mujoco"]
    provenance.check_study_versions(study, "the study")
    pretend(monkeypatch, "numpy")
    with pytest.raises(provenance.VersionMismatch, match="numpy"):
        provenance.check_study_versions(study, "the study")


def test_a_study_with_trials_but_no_versions_is_refused():
    study = optuna.create_study()
    study.add_trial(optuna.trial.create_trial(value=1.0))
    with pytest.raises(provenance.VersionMismatch, match="no versions recorded"):
        provenance.check_study_versions(study, "the study")


def test_the_cli_records_its_command_line(tmp_path):
    from selfex_marl.cli import main

    out = tmp_path / "b.json"
    assert main(["baselines", "--intervals", "1", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["provenance"]["command"] == ["selfex", "baselines", "--intervals", "1",
                                                                    "--json", str(out)]


def test_selfex_config_from_a_file_and_overrides(tmp_path):
    from selfex_marl.cli.main import build_parser, _selfex_config

    best = tmp_path / "best.json"
    best.write_text(json.dumps({"selfex": {"k_ext": 0.5, "expected_update": "last"}, "provenance": {}}))
    args = build_parser().parse_args(["--selfex-config", str(best), "--selfex", "k_int=0.25", "demo"])
    args.selfex = [tuple(kv) for kv in args.selfex]
    config = _selfex_config(args)
    assert (config.k_ext, config.k_int, config.expected_update) == (0.5, 0.25, "last")
    assert replace(config, k_ext=SelfExConfig().k_ext, k_int=SelfExConfig().k_int,
                   expected_update=SelfExConfig().expected_update) == SelfExConfig()
