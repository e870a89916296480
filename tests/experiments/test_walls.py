"""selfex walls: SelfEx over seeds beside each pattern, measures and a figure of every path."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from selfex_marl.experiments.walls import _rate

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_escape_rate_pools_visits_over_runs() -> None:
    # 1 escape of 2 visits and 2 of 2: 3 / 4; no visit at all: undefined
    assert _rate([{"visits": 2, "escapes": 1}, {"visits": 2, "escapes": 2}]) == 0.75
    assert _rate([{"visits": 0, "escapes": 0}]) != _rate([{"visits": 0, "escapes": 0}])  # nan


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
    assert len(list((out / "runs").glob("walls-*.json"))) == 2 * 2 + 5
