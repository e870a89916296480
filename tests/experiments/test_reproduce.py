"""``selfex reproduce`` end to end on a tiny budget, its resume, and the obstacle measures."""

from __future__ import annotations

import csv
import json
import os
import signal
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from selfex_marl.agents.config import SelfExConfig  # noqa: E402
from selfex_marl.config import CreatureConfig  # noqa: E402
from selfex_marl.envs.creature import CreatureEnv  # noqa: E402
from selfex_marl import cli  # noqa: E402
from selfex_marl.experiments.common.obstacles import (  # noqa: E402
    WallContactObserver,
    flag_runs,
    interval_flags,
    stuck_intervals,
    summarise,
)
from selfex_marl.experiments.common.rows import ROWS, extra_rows, plan_runs
from selfex_marl.experiments.common.run_store import load_record  # noqa: E402
from selfex_marl.patterns import PATTERN_NAMES  # noqa: E402

ROOT = Path(__file__).parents[2]
EXAMPLE = ROOT / "examples" / "phase_oscillator"
BEST = ROOT / "docs" / "results" / "search" / "best.json"
OTHER = "phase_oscillator:make_agents"  # the example controller, an extra row
TINY = ("--physics", "n_units=3", "--selfex", "k_a=4",
        "reproduce", "--runs", "2", "--intervals", "4", "--long-intervals", "6", "--fixed-mix-evaluations", "3",
        "--controller", OTHER, "--best", str(BEST))
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = ("figure5.png", "figure6.png", "figure6_all.png", "figure7.png")


def selfex(*args: str, cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "SELFEX_CACHE_DIR": str(cache), "PYTHONPATH": str(EXAMPLE)}
    return subprocess.run([sys.executable, "-m", "selfex_marl.cli", *args],
                          capture_output=True, text=True, timeout=300, env=env)


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, cache) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("reproduce") / "out"
    result = selfex(*TINY, "--out", str(out), cache=cache)
    assert result.returncode == 0, result.stderr
    return out, result


def test_writes_every_output(tiny):
    out, result = tiny
    for name in ("table2.md", "table2.csv", "verdict.json", "verdict.md", "obstacles.md", "summary.json", *FIGURES):
        assert (out / name).is_file(), name
    # every row over 2 jittered starts: (5 patterns, SelfEx, best, fixed mix, 3 ablations, the other
    # controller) x 2, the long runs, and the fixed-mix search's 3 candidates x its 5 starts
    assert len(list((out / "runs").glob("*.json"))) == 12 * 2 + 6 + 3 * 5
    found = json.loads((out / "fixed_mix.json").read_text())
    assert found["evaluations"] == 3 and found["starts"] == [100, 101, 102, 103, 104]
    assert (out / "convergence.csv").is_file() and (out / "convergence.png").read_bytes().startswith(PNG_MAGIC)
    assert "30 to compute" in result.stdout


def test_table_has_every_row_beside_the_paper(tiny):
    out, _ = tiny
    text = (out / "table2.md").read_text()
    for name in PATTERN_NAMES:
        assert f"| {name} | 2 |" in text
    assert "| SelfEx | 2 |" in text and "10.11 ± 0.13" in text  # the paper's SelfEx row beside ours
    assert "starts: jittered, noise scale 1" in text and "`reset_noise_scale=1.0`" in text
    assert "`n_units=3`" in text and "`force_scale=" in text  # the physics the numbers came from
    assert "`k_a=4`" in text  # and the SelfEx constants, --selfex included
    rows = list(csv.DictReader((out / "table2.csv").open()))
    assert [r["label"] for r in rows] == [*PATTERN_NAMES, "SelfEx", "SelfEx-best", "fixed-mix",
                                          *(row.label for row in ROWS[6:]), "phase_oscillator-make_agents"]
    assert "| best fixed mix found (offline search) | 2 |" in text
    assert "| SelfEx, best searched configuration | 2 |" in text
    assert {r["section"] for r in rows} == {"table2", "ablation", "other"}
    other = text[text.index("## Other controllers"):]
    assert f"| {OTHER} | 2 |" in other and "| SelfEx | 2 |" in other
    by_label = {r["label"]: r for r in rows}
    assert float(by_label["Type3"]["energy_mean"]) > 0 and by_label["Type3"]["paper_energy"] == "10"
    assert by_label["SelfEx-no-mutation"]["alpha_mean"] == "0"  # mutations off means none happened
    assert by_label["SelfEx-internal"]["paper_energy"] == ""
    for row in rows:  # every interval holds its mean
        for measure in ("energy", "avg_delta_s", "net_travel"):
            low, mean, high = (float(row[f"{measure}_{part}"]) for part in ("low", "mean", "high"))
            assert low <= mean <= high, (row["label"], measure)
    selfex_row = next(line for line in text.splitlines() if line.startswith("| SelfEx | 2 |"))
    low, high = float(by_label["SelfEx"]["avg_delta_s_low"]), float(by_label["SelfEx"]["avg_delta_s_high"])
    assert low < high and f"[{low:.3f}, {high:.3f}]" in selfex_row


def test_the_verdict_compares_both_selfex_rows_with_every_pattern(tiny):
    out, _ = tiny
    result = json.loads((out / "verdict.json").read_text())
    assert result["provenance"]["mujoco"] and result["runs"]["SelfEx-best"] == 2
    assert [(c["selfex"], c["pattern"]) for c in result["comparisons"]] == [
        (row, name) for row in ("SelfEx", "SelfEx-best") for name in PATTERN_NAMES]
    assert set(result["headline"]) == {"SelfEx", "SelfEx-best"}
    assert result["headline"]["SelfEx"]["headline"] in ("holds", "fails", "undecided")
    assert "| SelfEx-best | Type5 |" in (out / "verdict.md").read_text()

def test_figures_are_real_pngs(tiny):
    out, _ = tiny
    for name in FIGURES:
        path = out / name
        assert path.read_bytes()[:8] == PNG_MAGIC, name
        assert path.stat().st_size > 10_000, name
        image = plt.imread(path)
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200
        assert image[..., :3].std() > 0.05  # not a blank canvas


def test_summary_and_obstacles(tiny):
    out, _ = tiny
    summary = json.loads((out / "summary.json").read_text())
    assert summary["physics"]["n_units"] == 3 and summary["settings"]["runs"] == 2
    assert [row["label"] for row in summary["obstacles"]] == ["SelfEx", *PATTERN_NAMES]
    assert all(row["intervals"] == 6 for row in summary["obstacles"])
    assert summary["errors"] == [] and summary["runs_computed"] == 30
    assert summary["settings"]["start_noise"] == 1.0
    text = (out / "obstacles.md").read_text()
    assert all(f"| {name} | 6 |" in text for name in ("SelfEx", *PATTERN_NAMES))


def test_resume_recomputes_only_the_missing_run(tiny, cache, tmp_path):
    shared, _ = tiny
    out = tmp_path / "out"  # a copy: the other tests read the shared reproduce as it was made
    shutil.copytree(shared, out)
    runs = out / "runs"
    (missing,) = runs.glob("SelfEx-table-seed1-*.json")
    before = json.loads(missing.read_text())
    missing.unlink()
    mtimes = {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json")}
    result = selfex(*TINY, "--out", str(out), cache=cache)
    assert result.returncode == 0, result.stderr
    assert "29 reused" in result.stdout and "1 to compute" in result.stdout
    assert [line for line in result.stdout.splitlines() if line.startswith("computing")] == [
        f"computing {missing.name}"]
    assert {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json") if p != missing} == mtimes
    after = json.loads(missing.read_text())
    before.pop("wall_seconds"), after.pop("wall_seconds")
    assert after == before  # same seed, same run: deterministic


def test_sigint_keeps_finished_runs_and_a_rerun_completes(tmp_path, cache):
    out = tmp_path / "out"
    args = ("--physics", "n_units=3", "reproduce", "--runs", "2", "--intervals", "4", "--start-noise", "0",
            "--long-intervals", "24", "--workers", "1", "--upper-bound-evaluations", "0", "--out", str(out))
    env = {**os.environ, "SELFEX_CACHE_DIR": str(cache)}
    process = subprocess.Popen([sys.executable, "-m", "selfex_marl.cli", *args],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # a background shell may ignore SIGINT
    deadline = time.monotonic() + 120
    while not list((out / "runs").glob("*.json")) and time.monotonic() < deadline:
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert "interrupted" in stderr
    saved = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    assert 1 <= len(saved) < 19
    for name in saved:  # every file left is a whole, valid run
        record = json.loads((out / "runs" / name).read_text())
        assert record["key"] and record["result"]["intervals"] == record["spec"]["intervals"]
    assert not (out / "table2.md").exists()

    result = selfex(*args, cache=cache)
    assert result.returncode == 0, result.stderr
    assert f"{len(saved)} reused" in result.stdout
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json") if p.name in saved} == saved
    assert len(list((out / "runs").glob("*.json"))) == 19 and (out / "table2.md").exists()
    text = (out / "table2.md").read_text()  # the plain start: the patterns are deterministic, one run each
    assert "starts: the paper's plain start" in text and "| Type1 | 1 |" in text


def test_bad_arguments_and_unwritable_out_are_refused_before_running(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for args, message in (
        (("reproduce", "--runs", "0", "--out", str(tmp_path / "a")), "argument --runs: must be an int >= 1"),
        (("reproduce", "--long-intervals", "0", "--out", str(tmp_path / "a")), "--long-intervals"),
        (("reproduce", "--stuck-threshold", "-1", "--out", str(tmp_path / "a")), "--stuck-threshold"),
        (("reproduce", "--out", str(blocker)), "not a folder"),
        (("reproduce", "--out", str(blocker / "sub")), "cannot be written"),
        (("reproduce", "--controller", "nope", "--out", str(tmp_path / "a")), "unknown controller 'nope'"),
        (("reproduce", "--controller", "Type1", "--out", str(tmp_path / "a")), "has its own row already"),
        (("reproduce", "--start-noise", "2", "--out", str(tmp_path / "a")), "argument --start-noise: must be a number in [0, 1]"),
        (("--physics", "reset_noise_scale=0.5", "reproduce", "--out", str(tmp_path / "a")), "--start-noise"),
        (("reproduce", "--fixed-mix", str(blocker), "--out", str(tmp_path / "a")), "--fixed-mix"),
        (("reproduce", "--best", str(blocker), "--out", str(tmp_path / "a")), "--best"),
    ):
        assert cli.main(list(args)) == 2, args  # in-process: the same entry point, quicker
        captured = capsys.readouterr()
        assert message in captured.err, (args, captured.err)
        assert "pre-experiment" not in captured.out
    assert not (tmp_path / "a").exists()


def test_run_keys_follow_what_the_result_depends_on(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "testing"))  # breakers, a controller outside
    physics, selfex_config = CreatureConfig(n_units=3), SelfExConfig()
    specs = plan_runs(physics, selfex_config, 2, 4, 6, "prekey")
    assert len(specs) == len({s.file_name for s in specs}) == 19
    spec = next(s for s in specs if s.label == "SelfEx" and s.length == "table")
    assert spec.key == replace(spec).key
    for changed in (replace(spec, seed=1), replace(spec, intervals=5), replace(spec, pre_experiment_key="other"),
                    replace(spec, physics=replace(physics, friction=0.7)),
                    replace(spec, selfex=replace(selfex_config, k_ext=0.0))):
        assert changed.key != spec.key
    assert replace(spec, physics=replace(physics, max_intervals=99)).key == spec.key  # the spec's length counts
    path = tmp_path / "run.json"
    assert load_record(path, spec.key) is None
    path.write_text('{"key": "%s", "x": 1' % spec.key)  # truncated
    assert load_record(path, spec.key) is None
    path.write_text(json.dumps({"key": spec.key}))
    assert load_record(path, spec.key) == {"key": spec.key}
    assert load_record(path, "other") is None
    extra = extra_rows(["breakers:make_polite"])
    with_extra = plan_runs(physics, selfex_config, 2, 4, 6, "prekey", extra=extra)
    assert [s.file_name for s in with_extra if s.label == "breakers-make_polite"] == [
        f"breakers-make_polite-table-seed{s.seed}-{s.key}.json" for s in with_extra if s.label == "breakers-make_polite"]
    assert [s.seed for s in with_extra if s.label == "breakers-make_polite"] == [0, 1]
    other = next(s for s in with_extra if s.label == "breakers-make_polite")
    assert other.controller_code and other.key != replace(other, controller_code="edited").key
    perturbed = plan_runs(replace(physics, perturbation_probability=0.5), selfex_config, 2, 4, 6, "k")
    assert sum(1 for s in perturbed if s.label == "Type1" and s.length == "table") == 2
    mix = np.zeros((3, 2, 3))
    best = replace(selfex_config, k_a=1.5)
    for noise, seeds in ((0.0, [0]), (1.0, [0, 1, 2])):
        planned = plan_runs(replace(physics, reset_noise_scale=noise), selfex_config, 3, 4, 6, "k",
                            best=(best, "best-key"), mix=mix)
        table = [s for s in planned if s.length == "table"]
        assert [s.seed for s in table if s.label == "Type1"] == [s.seed for s in table if s.label == "fixed-mix"] == seeds
        assert {s.selfex for s in table if s.label == "SelfEx-best"} == {best}
        assert {s.pre_experiment_key for s in table if s.label == "SelfEx-best"} == {"best-key"}
        assert np.shape(next(s for s in table if s.label == "fixed-mix").options()["forces"]) == (3, 2, 3)


# -- obstacle measures, by hand ---------------------------------------------------------

def test_flag_runs_and_interval_flags():
    assert flag_runs([]) == []
    assert flag_runs([True, True, False, False, True]) == [(0, 2), (4, 5)]
    assert interval_flags([False, False, True, False, False, True], 3) == [False, True, True]


def test_stuck_needs_the_wall_and_a_small_delta_s():
    at_wall = [False, True, True, True, False]
    delta_s = [0.00, 0.01, 0.30, 0.049, 0.01]
    assert stuck_intervals(at_wall, delta_s, 0.05) == [False, True, False, True, False]
    with pytest.raises(ValueError):
        stuck_intervals([True], [0.1, 0.2], 0.05)


def test_summarise_a_toy_run():
    # 4 intervals = 8 steps. Interval 1 touches (step 3); interval 2 is near (clearance 0.8 at
    # step 4); interval 3 is far. Interval 0 is near only at step 1.
    contact = [False, False, False, True, False, False, False, False]
    clearance = [5.0, 0.9, 2.0, 0.0, 0.8, 3.0, 6.0, 7.0]
    delta_s = [0.2, 0.01, 0.02, 0.01]
    s = summarise(contact, clearance, delta_s, threshold=0.05)
    assert s["contact_steps"] == 1 and s["contact_intervals"] == 1
    assert s["flags"]["at_wall"] == [True, True, True, False]
    assert s["flags"]["stuck"] == [False, True, True, False]
    assert (s["at_wall_intervals"], s["stuck_intervals"], s["longest_stuck"]) == (3, 2, 2)
    assert (s["visits"], s["escapes"], s["first_contact_interval"]) == (1, 1, 1)
    assert s["outside_steps"] == 0
    # a visit running to the end is not an escape; past the wall is outside, not at the wall
    s = summarise([False, False, True, True], [9.0, 9.0, 0.0, -3.0], [0.3, 0.01], threshold=0.05)
    assert (s["visits"], s["escapes"], s["stuck_intervals"], s["outside_steps"]) == (1, 0, 1, 1)
    with pytest.raises(ValueError):
        summarise([False], [1.0], [0.1], threshold=0.05)  # 1 interval needs 2 steps


def test_observer_sees_a_chain_pushed_into_a_wall():
    config = CreatureConfig(n_units=2, arena_size=5.0)  # chain ends 1.1 from the centre, walls at 2.5
    env = CreatureEnv(config)
    observer = WallContactObserver()
    env.reset(seed=0)
    observer.on_reset(env)
    assert observer.contact == []
    for _ in range(4):  # every cube pushes along +X: the chain slides into the east wall
        _, _, _, _, infos = env.step({a: np.array([1.0, 0.0, 0.0]) for a in env.agents})
        observer.on_step(env, infos)
    env.close()
    assert observer.contact[-1] and observer.units_in_contact[-1] >= 1
    assert abs(observer.clearance[-1]) < 0.3
    assert len(observer.contact) == len(observer.clearance) == 4
