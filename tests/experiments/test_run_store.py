"""The run store's one naming of run files, and the run folders named before it."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.common.run_store import (
    LONG,
    RUN_NAME,
    TABLE,
    RunSpec,
    adopt_earlier_names,
    load_record,
    prepare_out,
    run_path,
)
from selfex_marl.experiments.walls import study as walls

PHYSICS = CreatureConfig(n_units=3)


def spec_of(label: str = "Type1", seed: int = 3, length: str = TABLE, **changes) -> RunSpec:
    controller = "selfex" if label.startswith("SelfEx") or label == "search" else label
    controller = "open-loop" if label == "fixed-mix" else controller
    return replace(RunSpec(label, controller, seed, 4, length, PHYSICS, None, None, "code"), **changes)


def record_of(spec: RunSpec) -> dict:
    """A run file's content, as JSON gives it back."""
    return json.loads(json.dumps({"key": spec.key, "spec": spec.describe(), "result": {"energy": 1.0}}))


def test_every_run_file_is_named_by_its_label_length_seed_and_key(tmp_path):
    spec = spec_of("SelfEx default", 10, LONG)
    assert run_path(tmp_path, spec) == tmp_path / f"SelfEx default-long-seed10-{spec.key}.json"
    assert RUN_NAME.search(spec.file_name) and spec_of(seed=4).file_name != spec_of().file_name
    other = spec_of(intervals=5)  # the same row and seed, other settings (a search's trials): side by side
    assert other.file_name != spec_of().file_name


@pytest.mark.parametrize(("earlier", "spec"), [
    ("walls-{label}-seed{seed}-{key}.json", spec_of("SelfEx best", 11, LONG)),  # walls
    ("{label}-seed{seed}-{key}.json", spec_of("search", 100)),  # search, constrained search
    ("{label}-{key}.json", spec_of("Type4", 0)),  # the Pareto report's patterns
    ("{label}-{key}.json", spec_of("fixed-mix", 101)),  # fixed-mix
    ("{label}-{length}-seed{seed}.json", spec_of("SelfEx-best", 2)),  # reproduce, ensemble
])
def test_a_folder_named_before_is_renamed_and_its_runs_reused(tmp_path, earlier, spec):
    out = tmp_path / "out"
    runs = prepare_out(out)
    old = runs / earlier.format(label=spec.label, seed=spec.seed, key=spec.key, length=spec.length)
    old.write_text(json.dumps(record_of(spec)))
    runs = prepare_out(out)  # what every study calls first
    assert not old.exists() and load_record(run_path(runs, spec), spec.key) == record_of(spec)
    assert [p.name for p in runs.glob("*.json")] == [spec.file_name]


def test_a_run_under_both_names_is_kept_once_and_other_files_are_left(tmp_path):
    spec = spec_of()
    (tmp_path / f"Type1-{spec.key}.json").write_text(json.dumps(record_of(spec)))
    (tmp_path / f"Type1-seed3-{spec.key}.json").write_text(json.dumps(record_of(spec)))
    for name, text in (("notes.json", '{"a": 1}'), ("broken.json", '{"key": '), ("list.json", "[1]"),
                       ("odd.json", json.dumps({**record_of(spec), "key": "../x"}))):
        (tmp_path / name).write_text(text)
    assert adopt_earlier_names(tmp_path) == 2
    assert sorted(p.name for p in tmp_path.glob("*.json")) == sorted(
        [spec.file_name, "notes.json", "broken.json", "list.json", "odd.json"])
    assert adopt_earlier_names(tmp_path) == 0  # each file read once: the renamed one is not read again


class NoWork:
    """An executor for a study that finds every run on disk."""

    def describe(self) -> str:
        return "nothing"

    def submit(self, *args, **kwargs):
        raise AssertionError("a run on disk was computed again")


def test_walls_reuses_the_runs_of_a_folder_named_before(tmp_path):
    settings = walls.Settings(seeds=(1,), intervals=4)
    rows = {walls.DEFAULT_LABEL: (None, "prekey")}
    runs = walls.plan(PHYSICS, rows, settings, "code")
    out = tmp_path / "out"
    runs_dir = prepare_out(out)
    for spec in (spec for specs in runs.values() for spec in specs):  # as walls named them before
        (runs_dir / f"walls-{spec.label}-seed{spec.seed}-{spec.key}.json").write_text(json.dumps(record_of(spec)))
    records = walls.measure(NoWork(), runs, prepare_out(out), None)
    assert {label: [r["key"] for r in found] for label, found in records.items()} == {
        label: [spec.key for spec in specs] for label, specs in runs.items()}
    assert not list(runs_dir.glob("walls-*.json"))


def test_a_run_with_faults_is_keyed_by_them_and_a_plain_runs_key_is_as_before(tmp_path):
    plain = spec_of("Type1")
    faulted = replace(plain, faults=("kill:unit_1@1",))
    assert "faults" not in plain.describe() and "transport" not in plain.describe()  # earlier runs' keys unchanged
    assert faulted.describe() == {**plain.describe(), "faults": ["kill:unit_1@1"], "transport": "tcp"}
    assert len({plain.key, faulted.key, replace(plain, faults=("kill:unit_2@1",)).key}) == 3
    path = run_path(tmp_path, plain)
    path.write_text(json.dumps(record_of(plain)))
    assert load_record(path, faulted.key) is None and load_record(path, plain.key) is not None
    assert run_path(tmp_path, faulted) != path
