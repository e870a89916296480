"""``selfex demo`` end to end, as a newcomer runs it (a tiny budget)."""

from __future__ import annotations

import json
import subprocess
import sys

from rerun.chunk import RrdReader

from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.telemetry import entities


def test_demo_compares_patterns_and_selfex_and_records_selfex(tmp_path):
    out = tmp_path / "demo"
    result = subprocess.run(
        [sys.executable, "-m", "selfex_marl.cli", "--physics", "n_units=3", "demo", "--intervals", "2",
         "--seed", "3", "--out", str(out), "--cache-dir", str(tmp_path / "cache")],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    for name in (*PATTERN_NAMES, "SelfEx"):
        assert f"| {name} |" in result.stdout
    assert "seed 3" in result.stdout and "2 intervals" in result.stdout
    assert "open it with: " in result.stdout and result.stdout.rstrip().splitlines()[-2].endswith(
        f"rerun {out / 'selfex.rrd'}")
    assert "demo: 100%" in result.stderr and "interval/s" not in result.stdout  # progress on stderr only
    data = json.loads((out / "results.json").read_text())
    assert "demo" in data.pop("provenance")["command"]
    assert list(data) == [*PATTERN_NAMES, "SelfEx"]
    assert data["Type3"]["energy"] == 3.0  # Table 2 has 10 for ten cubes
    assert data["SelfEx"]["intervals"] == 2 and data["SelfEx"]["seed"] == 3
    assert data["SelfEx"]["messages"] > 0
    assert (out / "table.md").read_text() in result.stdout
    reader = RrdReader(out / "selfex.rrd")
    (recording,) = reader.recordings()
    assert recording.application_id == entities.APPLICATION_ID
    assert {chunk.entity_path for chunk in reader.stream()} >= {entities.IMMUNE_HEAT_MAP, entities.MESSAGES}


def test_demo_on_bullet_prints_the_patterns_and_selfex_beside_table_2_and_names_the_engine(tmp_path):
    out = tmp_path / "demo"
    result = subprocess.run(
        [sys.executable, "-m", "selfex_marl.cli", "--physics", "engine=bullet", "--physics", "n_units=3", "demo",
         "--intervals", "2", "--seed", "1", "--out", str(out), "--cache-dir", str(tmp_path / "cache")],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    for name in (*PATTERN_NAMES, "SelfEx"):
        assert f"| {name} |" in result.stdout
    assert result.stdout.splitlines()[0].endswith("3 units, on Bullet")
    provenance = json.loads((out / "results.json").read_text())["provenance"]
    assert "pybullet" in provenance and "engine=bullet" in provenance["command"]
