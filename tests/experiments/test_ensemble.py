"""``selfex ensemble``: the physics it runs, the ranking and τ, the table and its answers (on
constructed data), gathering other MuJoCo versions, and the command end to end on a tiny budget."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.ensemble import study as ensemble
from selfex_marl.experiments.ensemble import report as ensemble_report
from selfex_marl.experiments.common import verdict
from selfex_marl.experiments.calibration.constants import SEARCH_SPACE
from selfex_marl.experiments.common.statistics import kendall_tau
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.provenance import versions

ROOT = Path(__file__).parents[2]
BEST = ROOT / "docs" / "results" / "search" / "best.json"
CALIBRATED = [searched.name for searched in SEARCH_SPACE]
"""The constants the command line varies: the calibration's searched ones."""
CANDIDATES = sorted((ROOT / "docs" / "results" / "calibration").glob("candidate50_*.json"))
PAPER_ORDER = ("Type4", "Type1", "Type5", "Type2", "Type3")  # Table 2's avgΔS, largest first (2 = 3)


def test_the_ensemble_holds_the_defaults_the_candidates_and_each_step(tmp_path):
    base = CreatureConfig()
    same = tmp_path / "candidate50_A.json"
    same.write_text(json.dumps({"params": {"force_scale": base.force_scale, "friction": base.friction}}))
    other = tmp_path / "candidate50_B.json"
    other.write_text(json.dumps({"params": {"force_scale": 21.5, "friction": base.friction}}))
    found = ensemble.members(base, [same, other], CALIBRATED)
    assert [m.key for m in found[:2]] == ["defaults", "candidate-B"]
    assert found[0].name == "defaults (= candidate A)" and found[0].physics == base
    assert found[1].changes == (("force_scale", 21.5),) and found[1].physics.force_scale == 21.5
    steps = found[2:]
    assert len(steps) == 2 * len(SEARCH_SPACE) and len({m.key for m in found}) == len(found)
    for m in steps:
        (name, value), = m.changes
        assert value == pytest.approx(getattr(base, name) * (0.95 if "minus" in m.key else 1.05))
        assert replace(m.physics, **{name: getattr(base, name)}) == base


def test_the_committed_candidate_a_is_the_defaults():
    found = ensemble.members(CreatureConfig(), CANDIDATES, CALIBRATED)
    assert found[0].name == "defaults (= candidate A)"
    assert [m.key for m in found[1:4]] == ["candidate-B", "candidate-C", "candidate-D"]


@pytest.mark.parametrize("content", ['{"params": {"no_such_field": 1}}', "not json", '{"params": {}}'])
def test_a_bad_candidate_is_named(tmp_path, content):
    path = tmp_path / "candidate50_X.json"
    path.write_text(content)
    with pytest.raises(ValueError, match="candidate50_X.json"):
        ensemble.members(CreatureConfig(), [path], CALIBRATED)


def test_vectorised_tau_counts_ties_as_kendall_tau_does():
    rng = np.random.default_rng(3)
    target = [0.26, 0.21, 0.21, 0.33, 0.25]  # Table 2: a tie
    means = np.round(rng.random((200, 5)), 1)  # many ties in the means too
    expected = []
    for row in means:
        try:
            expected.append(kendall_tau(list(row), target))
        except ValueError:
            expected.append(np.nan)
    np.testing.assert_allclose(ensemble_report.taus(means, target), expected, equal_nan=True)


def test_ranking_orders_by_mean_and_brackets_tau():
    rng = np.random.default_rng(0)
    centre = {"Type1": 0.26, "Type2": 0.21, "Type3": 0.20, "Type4": 0.33, "Type5": 0.25}
    values = {name: list(mean + 0.002 * rng.standard_normal(20)) for name, mean in centre.items()}
    found = ensemble_report.ranking(values, resamples=2000)
    assert found["ranking"] == ["Type4", "Type1", "Type5", "Type2", "Type3"]
    tau = found["kendall_tau"]
    assert tau["mean"] == pytest.approx(kendall_tau([float(np.mean(values[n])) for n in PATTERN_NAMES],
                                                    [0.26, 0.21, 0.21, 0.33, 0.25]))
    assert tau["low"] <= tau["mean"] <= tau["high"]
    assert ensemble_report.ranking(values, resamples=2000) == found  # seeded


def test_reversed_ranking_is_tau_near_minus_one_and_one_pattern_has_none():
    reverse = {name: [1.0 - 2 * i / 10] * 3 for i, name in enumerate(reversed(PAPER_ORDER))}
    assert ensemble_report.ranking(reverse)["kendall_tau"]["mean"] < -0.9
    assert ensemble_report.ranking({"Type1": [0.2, 0.3]}) == {"ranking": ["Type1"], "kendall_tau": None}


def _entry(key: str, selfex_shift: float, mujoco: str = "4.1.0") -> dict:
    """A member.json made of constructed runs: patterns at Table 2's order, SelfEx at Type2 + shift."""
    base = {"Type1": 0.26, "Type2": 0.21, "Type3": 0.20, "Type4": 0.33, "Type5": 0.25}
    energy = {"Type1": 12.0, "Type2": 15.0, "Type3": 10.0, "Type4": 12.0, "Type5": 15.0}
    runs = {name: {"avg_delta_s": [v, v + 0.001, v - 0.001], "net_travel": [v / 2] * 3, "energy": [energy[name]] * 3}
            for name, v in base.items()}
    s = base["Type4"] + selfex_shift
    runs["SelfEx"] = {"avg_delta_s": [s, s + 0.002, s - 0.002], "net_travel": [0.1] * 3, "energy": [10.0, 10.1, 9.9]}
    stats = {name: {"avg_delta_s_mean": float(np.mean(r["avg_delta_s"])), "avg_delta_s_low": min(r["avg_delta_s"]),
                    "avg_delta_s_high": max(r["avg_delta_s"])} for name, r in runs.items()}
    return {"key": key, "name": key, "mujoco": mujoco, "rows": stats,
            **ensemble_report.ranking({n: runs[n]["avg_delta_s"] for n in PATTERN_NAMES}, resamples=500),
            "verdict": verdict.verdict(runs, ["SelfEx", "SelfEx-best"], list(PATTERN_NAMES)), "compute_seconds": 1.0}


def test_answers_and_conclusions_say_when_the_verdict_depends_on_the_physics():
    above, below = _entry("defaults", +0.05), _entry("viscosity-plus5", -0.05)
    answers = ensemble_report.answers([above, below])
    assert answers[0]["SelfEx"]["headline"] == verdict.HOLDS and answers[1]["SelfEx"]["headline"] == verdict.FAILS
    assert answers[1]["SelfEx"]["beats_on_avg_delta_s"]["Type4"] == verdict.FAILS
    assert answers[1]["SelfEx"]["beats_on_avg_delta_s"]["Type1"] == verdict.HOLDS
    assert "SelfEx-best" not in answers[0] and answers[0]["farthest_pattern"] == "Type4"
    found = ensemble_report.conclusions([above, below])
    assert found["depends_on_physics"]["SelfEx"] == {"headline": True, "beats_on_avg_delta_s": ["Type4"]}
    assert found["rows"]["SelfEx"]["headline"] == {verdict.HOLDS: 1, verdict.FAILS: 1}
    same = ensemble_report.conclusions([above, _entry("friction-plus5", +0.06)])
    assert same["depends_on_physics"]["SelfEx"] == {"headline": False, "beats_on_avg_delta_s": []}
    assert "is the same on every physics" in "\n".join(ensemble_report.summary_lines(same))


def test_the_table_has_a_line_per_physics_and_selfex_row():
    result = {"settings": {"runs": 3, "intervals": 20, "start_noise": 1.0, "best": None, "executor": "1 local process"},
              "members": [_entry("defaults", +0.05), _entry("defaults", -0.05, mujoco="4.2.0")],
              "compute_seconds": 2.0, "wall_seconds": 3.0, "left_out": ["x/member.json: made with other settings"],
              "not_run": ["viscosity +5% (2.52)"]}
    result["conclusions"] = ensemble_report.conclusions(result["members"])
    text = ensemble_report.format_table(result)
    lines = [line for line in text.splitlines() if line.startswith("| defaults")]
    assert len(lines) == 2 and "| 4.1.0 | 4 > 1 > 5 > 2 > 3 |" in lines[0] and "| 4.2.0 |" in lines[1]
    assert "↑" in lines[0] and "↓" in lines[1] and lines[0].endswith("| holds |")
    assert "Table 2: 4 > 1 > 5 > 2 = 3" in text and "differs between physics" in text and "Left out:" in text
    assert "Not run yet under this MuJoCo (the same command computes them, keeping every run made so far): " \
           "viscosity +5% (2.52)." in text


def _member_file(folder: Path, entry: dict) -> None:
    folder.mkdir(parents=True)
    (folder / ensemble.MEMBER_FILE).write_text(json.dumps(entry))


def test_gather_adds_earlier_and_other_versions_members_made_with_the_same_plan_and_physics(tmp_path):
    found = ensemble.members(CreatureConfig(), [], CALIBRATED)
    selfex, settings = SelfExConfig(), ensemble.Settings(runs=3)
    plan = ensemble.plan(selfex, settings)
    mine = versions()["mujoco"]
    for version, key, member_plan in (("9.9.9", "defaults", plan), ("9.9.9", "viscosity-plus5", plan),
                                      ("9.9.8", "defaults", {**plan, "runs": 4}), (mine, "defaults", plan),
                                      (mine, "friction-plus5", plan)):
        physics = next(asdict(m.physics) for m in found if m.key == key)
        _member_file(tmp_path / f"mujoco-{version}" / key,
                     {"key": key, "mujoco": version, "plan": member_plan, "physics": physics, "compute_seconds": 1})
    ran = [{"key": "defaults", "mujoco": mine}]
    entries, left_out = ensemble.gather(tmp_path, ran, found, selfex, settings)
    assert [(e["key"], e["mujoco"]) for e in entries] == [("defaults", mine), ("friction-plus5", mine),
                                                          ("defaults", "9.9.9"), ("viscosity-plus5", "9.9.9")]
    assert len(left_out) == 1 and "mujoco-9.9.8" in left_out[0]


def test_add_to_verdict_keeps_the_verdict_and_refuses_a_file_that_is_none(tmp_path):
    path = tmp_path / "verdict.json"
    path.write_text(json.dumps({"headline": {"SelfEx": {}}, "provenance": {"mujoco": "4.1.0"}}))
    data = ensemble.read_verdict(path)
    ensemble.add_to_verdict(path, data, {"answers": [{"physics": "defaults"}], "conclusions": {}, "settings": {}})
    written = json.loads(path.read_text())
    assert written["headline"] == {"SelfEx": {}} and written["provenance"] == {"mujoco": "4.1.0"}
    assert written["ensemble"]["physics"] == [{"physics": "defaults"}] and "provenance" in written["ensemble"]
    (tmp_path / "other.json").write_text("{}")
    with pytest.raises(ValueError, match="not a verdict.json"):
        ensemble.read_verdict(tmp_path / "other.json")


def _selfex(*args: str, cache: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "selfex_marl.cli", *args], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "SELFEX_CACHE_DIR": str(cache)})


def test_a_tiny_ensemble_end_to_end_and_its_rerun_reuses_every_run(tmp_path):
    out, cache = tmp_path / "ensemble", tmp_path / "cache"
    args = ("--physics", "n_units=3", "ensemble", "--runs", "2", "--intervals", "2", "--workers", "2",
            "--members", "viscosity-plus5", "--best", str(BEST), "--out", str(out))
    first = _selfex(*args, cache=cache)
    assert first.returncode == 0, first.stderr
    result = json.loads((out / "ensemble.json").read_text())
    assert [m["key"] for m in result["members"]] == ["viscosity-plus5"]
    assert len(result["not_run"]) == len(ensemble.members(CreatureConfig(), CANDIDATES, CALIBRATED)) - 1
    assert result["runs_computed"] == 7 * 2 and result["provenance"]["mujoco"] == versions()["mujoco"]
    for member in result["members"]:
        assert set(member["rows"]) == {*PATTERN_NAMES, "SelfEx", "SelfEx-best"}
        assert {row["runs"] for row in member["rows"].values()} == {2}
        assert set(member["verdict"]["headline"]) == {"SelfEx", "SelfEx-best"}
    assert "| viscosity +5% (2.52) |" in (out / "ensemble.md").read_text()
    again = _selfex(*args, cache=cache)
    assert again.returncode == 0 and "0 runs computed" in again.stdout
    refused = _selfex("ensemble", "--members", "nonsense", "--out", str(out), cache=cache)
    assert refused.returncode == 2 and "force_scale-minus5" in refused.stderr
