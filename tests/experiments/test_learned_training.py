"""A training step of the learned controller on a tiny budget, its resumption, its checkpoint's refusals
(truncated, tampered, pickled), and its decentralisation."""

from __future__ import annotations

import json
import os
import pickle
import re
import shutil
from dataclasses import replace

import numpy as np
import pytest

from selfex_marl.agents.learned import load_policy
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.learned.train import (
    CHECKPOINT, OLD_CHECKPOINT, CheckpointError, TrainSettings, score, train)
from selfex_marl.provenance import NUMERIC_PACKAGES, VersionMismatch, versions
from selfex_marl.runtime.executor import LocalExecutor
from selfex_marl.testing import check_decentralised
from tests.conftest import pretend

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
    unbroken, _ = load_policy(tmp_path / "b" / "policy.npz")
    assert all(np.array_equal(getattr(policy, k), getattr(unbroken, k)) for k in ("w1", "b1", "w2", "b2"))
    assert policy.width == 2 and meta["generations"] == 2 and "provenance" in meta
    assert meta["objective"]["measure"] == "net_travel" and meta["training_seeds"] == [1000]
    with pytest.raises(ValueError, match="other settings"):
        train(PHYSICS, replace(TINY, width=3), 3, LocalExecutor(1), tmp_path / "a", progress=False)


def test_the_training_reports_its_wall_time_and_a_checkpoint_without_one_still_resumes(trained, tmp_path):
    with np.load(trained / CHECKPOINT, allow_pickle=False) as data:
        seconds = json.loads(str(data["meta"]))["seconds"]
    assert len(seconds) == 2 and all(t > 0 for t in seconds)
    out = tmp_path / "out"
    shutil.copytree(trained, out)
    _rewrite(out, meta=lambda meta: np.array(json.dumps({**json.loads(str(meta)), "seconds": None})))
    record = train(PHYSICS, TINY, 3, LocalExecutor(1), out, progress=False)
    assert record["timed_generations"] == 1 and record["wall_seconds"] > 0
    assert record["episodes_per_second"] == pytest.approx(TINY.population * TINY.episodes / record["wall_seconds"])


def test_the_score_penalises_energy_over_the_cheapest_pattern():
    run = {"n_units": 10, "net_travel": 0.2, "avg_delta_s": 0.3, "failed": False}
    assert score([{**run, "energy": 10.0}], "net_travel") == pytest.approx(0.2)
    assert score([{**run, "energy": 15.0}], "net_travel") == pytest.approx(0.2 - 0.5)
    assert score([{**run, "energy": 5.0, "failed": True}], "avg_delta_s") < -1


def test_the_learned_controller_is_decentralised_over_tcp():
    check_decentralised("learned", n_units=3, intervals=2, transport="tcp")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A finished tiny training of 2 generations: its folder."""
    out = tmp_path_factory.mktemp("trained")
    with LocalExecutor(1) as executor:
        train(PHYSICS, TINY, 2, executor, out, progress=False)
    return out


def _rewrite(out, **changes):
    with np.load(out / CHECKPOINT, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    for name, change in changes.items():
        arrays[name] = change(arrays.get(name))
    with open(out / CHECKPOINT, "wb") as file:
        np.savez(file, **arrays)


def _reseeded_key(key):
    key = key.copy()
    key[0] = np.random.RandomState(7).get_state()[1]
    return key


CORRUPTIONS = {
    "truncated": (lambda out: (out / CHECKPOINT).write_bytes((out / CHECKPOINT).read_bytes()[:700]),
                  "not a readable checkpoint"),
    "empty": (lambda out: (out / CHECKPOINT).write_bytes(b""), "not a readable checkpoint"),
    "a NaN score": (lambda out: _rewrite(out, scores=lambda a: np.where(a == a.max(), np.nan, a)), "not finite"),
    "scores of another shape": (lambda out: _rewrite(out, scores=lambda a: a[:, :2]), "scores is float64 of shape"),
    "a random state of another type": (lambda out: _rewrite(out, random_key=lambda a: a.astype(np.float64)),
                                       "random_key is float64"),
    "another score": (lambda out: _rewrite(out, scores=lambda a: a + 1e-9), "does not match its scores"),
    "another random state": (lambda out: _rewrite(out, random_key=_reseeded_key),
                             "replaying generation 1 does not give the candidates"),
    "meta that is not JSON": (lambda out: _rewrite(out, meta=lambda a: np.array("{not json")), "not JSON"),
    "a pickled object array": (lambda out: _rewrite(out, meta=lambda a: np.array([{"a": 1}], dtype=object)),
                               "not a readable checkpoint"),
    "an extra array": (lambda out: _rewrite(out, weights=lambda a: np.zeros(3)), "missing or unexpected"),
}


@pytest.mark.parametrize("corruption", CORRUPTIONS)
def test_a_bad_checkpoint_is_refused_naming_the_file_and_nothing_is_changed(trained, tmp_path, corruption):
    out = tmp_path / "out"
    shutil.copytree(trained, out)
    corrupt, reason = CORRUPTIONS[corruption]
    corrupt(out)
    before = {path.name: path.read_bytes() for path in out.iterdir()}
    with pytest.raises(CheckpointError, match=re.escape(str(out / CHECKPOINT))) as refusal:
        train(PHYSICS, TINY, 3, LocalExecutor(1), out, progress=False)
    assert reason in str(refusal.value)
    assert {path.name: path.read_bytes() for path in out.iterdir()} == before


def _without_provenance(meta):
    record = json.loads(str(meta))
    del record["provenance"]
    return np.array(json.dumps(record))


def test_a_checkpoint_names_its_versions_and_one_of_other_versions_is_not_resumed(trained, tmp_path, monkeypatch):
    with np.load(trained / CHECKPOINT, allow_pickle=False) as data:
        made_with = json.loads(str(data["meta"]))["provenance"]
    assert {name: made_with[name] for name in NUMERIC_PACKAGES} == versions()
    out, unrecorded = tmp_path / "out", tmp_path / "unrecorded"
    shutil.copytree(trained, out)
    shutil.copytree(trained, unrecorded)
    _rewrite(unrecorded, meta=_without_provenance)
    with pytest.raises(VersionMismatch, match=re.escape(str(unrecorded / CHECKPOINT)) + ".*no versions recorded"):
        train(PHYSICS, TINY, 3, LocalExecutor(1), unrecorded, progress=False)
    pretend(monkeypatch, "mujoco")
    before = {path.name: path.read_bytes() for path in out.iterdir()}
    with pytest.raises(VersionMismatch, match=r"mujoco .* \(now 9\.9\.9\)"):
        train(PHYSICS, TINY, 3, LocalExecutor(1), out, progress=False)
    assert {path.name: path.read_bytes() for path in out.iterdir()} == before
    record = train(PHYSICS, TINY, 3, LocalExecutor(1), out, progress=False, allow_version_mix=True)
    assert record["generations"] == 3


class _Payload:
    """Unpickling it makes the folder ``marker``: proof that a file was unpickled."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.mkdir, (str(self.marker),)


@pytest.mark.parametrize("name", [OLD_CHECKPOINT, CHECKPOINT])
def test_a_pickle_checkpoint_is_refused_and_never_unpickled(tmp_path, name):
    out, marker = tmp_path / "out", tmp_path / "unpickled"
    out.mkdir()
    (out / name).write_bytes(pickle.dumps({"es": _Payload(marker)}))
    with pytest.raises(CheckpointError, match=re.escape(str(out / name))) as refusal:
        train(PHYSICS, TINY, 1, LocalExecutor(1), out, progress=False)
    assert not marker.exists()
    assert ("old pickle format" in str(refusal.value) and "start over" in str(refusal.value)
            if name == OLD_CHECKPOINT else "not a readable checkpoint" in str(refusal.value))


@pytest.mark.parametrize("field, value, message", [
    ("hidden", 0, "--hidden must be an int >= 1"), ("popsize", 1, "--popsize must be an int >= 2"),
    ("width", 17, "--width must be an int in 0..16"), ("sigma", float("nan"), "--sigma must be a finite number"),
    ("start_noise", 1.5, "--start-noise must be a number in"), ("objective", "far", "--objective must be one of"),
    ("energy_budget", 0.0, "--energy-budget: the energy budget must be"), ("seed", -1, "--seed must be an int >= 0")])
def test_a_bad_training_setting_is_refused_naming_it(field, value, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        TrainSettings(**{field: value})


def test_the_population_is_cma_es_own_for_the_dimension_unless_given():
    assert TrainSettings().population == 18  # 143 weights at 4 hidden and width 4: 4 + ⌊3 ln 143 = 14.9⌋
    assert replace(TrainSettings(), popsize=7).population == 7


def test_a_training_under_its_budget_never_spends_more_and_its_policy_keeps_the_budget(tmp_path):
    settings = replace(TINY, energy_budget=0.5)
    with LocalExecutor(1) as executor:
        record = train(PHYSICS, settings, 1, executor, tmp_path, progress=False)
    assert all(run["energy"] <= 0.5 * PHYSICS.n_units for run in record["best"]["runs"])
    assert load_policy(tmp_path / "policy.npz")[0].budget == 0.5
    assert record["objective"]["energy_budget"] == 0.5


def test_the_train_command_reads_its_options_from_the_settings(capsys):
    from tests.cli.conftest import refused

    assert "--width" in refused(capsys, "train", "--out", "x", "--width", "-1")
    assert "energy budget" in refused(capsys, "train", "--out", "x", "--energy-budget", "nan")


def test_a_finished_training_run_again_writes_nothing(tmp_path, capsys):
    from selfex_marl.cli import main

    out = tmp_path / "out"
    argv = ["--physics", "n_units=3", "train", "--out", str(out), "--generations", "1", "--popsize", "3",
            "--episodes", "1", "--intervals", "2", "--hidden", "2", "--width", "2"]
    assert main(argv) == 0
    assert "wrote" in capsys.readouterr().out
    before = {path.name: (path.read_bytes(), path.stat().st_mtime_ns) for path in out.iterdir()}
    assert main(argv) == 0
    assert "nothing written" in capsys.readouterr().out
    assert {path.name: (path.read_bytes(), path.stat().st_mtime_ns) for path in out.iterdir()} == before
