"""selfex walls: SelfEx over seeds beside each pattern, measures and a figure of every path."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from selfex_marl.experiments.walls.study import Settings, summarise

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_each_controller_gets_means_with_intervals_and_pooled_ratios() -> None:
    runs = [{"visits": 2, "escapes": 1, "stuck_intervals": 0, "at_wall_intervals": 10, "longest_stuck": 0},
            {"visits": 2, "escapes": 2, "stuck_intervals": 5, "at_wall_intervals": 10, "longest_stuck": 3}]
    still = [{"visits": 0, "escapes": 0, "stuck_intervals": 0, "at_wall_intervals": 0, "longest_stuck": 0}]
    means = summarise({"a": runs, "b": still}, 0.05)["means"]
    assert means["a"]["escape_rate"]["mean"] == 0.75 and means["a"]["stuck_share"]["mean"] == 0.25
    assert means["a"]["visits"] == {"mean": 2.0, "low": 2.0, "high": 2.0}
    assert means["a"]["longest_stuck"]["low"] == 0 and means["a"]["longest_stuck"]["high"] == 3
    assert means["b"]["escape_rate"] is None and means["b"]["runs"] == 1  # no visit: undefined


def test_settings_name_what_is_out_of_range() -> None:
    for bad, option in (({"seeds": ()}, "--seeds"), ({"seeds": (1, 1)}, "--seeds"), ({"intervals": 0}, "--intervals"),
                        ({"stuck_threshold": float("nan")}, "--stuck-threshold")):
        with pytest.raises(ValueError, match=option):
            Settings(**bad)


def test_tiny_walls_run(tmp_path) -> None:
    best = tmp_path / "best.json"
    best.write_text(json.dumps({"selfex": {"k_p": 2.0, "tie_on": "stimulus"}}))
    env = {**os.environ, "SELFEX_CACHE_DIR": str(tmp_path / "cache")}
    out = tmp_path / "out"
    result = subprocess.run(
        [sys.executable, "-m", "selfex_marl.cli", "--physics", "n_units=3", "walls", "--best", str(best),
         "--seeds", "1,2", "--intervals", "4", "--workers", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "walls.json").read_text())
    assert list(summary["means"]) == ["SelfEx default", "SelfEx best", "Type1", "Type2", "Type3", "Type4", "Type5"]
    assert summary["means"]["SelfEx best"]["runs"] == 2 and summary["means"]["Type1"]["runs"] == 1
    assert [r["seed"] for r in summary["per_run"]["SelfEx default"]] == [1, 2]
    text = (out / "walls.md").read_text()
    assert "| SelfEx best | 2 |" in text and "`tie_on=stimulus`" in text
    assert (out / "walls.png").read_bytes()[:8] == PNG_MAGIC
    assert len(list((out / "runs").glob("*-long-seed*-*.json"))) == 2 * 2 + 5  # run_store.run_name
    assert summary["means"]["SelfEx best"]["visits"].keys() == {"mean", "low", "high"}

    # the report again from walls.json alone: the same table, the runs' provenance kept
    (out / "runs").rename(tmp_path / "moved")
    command = [sys.executable, "-m", "selfex_marl.cli", "--physics", "n_units=3", "walls", "--best", str(best),
               "--seeds", "1,2", "--intervals", "4", "--out", str(out), "--report-only"]
    again = subprocess.run(command, capture_output=True, text=True, timeout=120, env=env)
    assert again.returncode == 0, again.stderr
    rebuilt = json.loads((out / "walls.json").read_text())
    assert rebuilt["means"] == summary["means"] and rebuilt["runs_provenance"] == summary["provenance"]
    table = [line for line in text.splitlines() if line.startswith("|")]
    assert [line for line in (out / "walls.md").read_text().splitlines() if line.startswith("|")] == table
    other = subprocess.run([*command, "--seeds", "1,3"], capture_output=True, text=True, timeout=120, env=env)
    assert other.returncode == 2 and "other seeds (--seeds)" in other.stderr
