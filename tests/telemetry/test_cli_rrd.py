"""``selfex run --rrd`` end to end, as a user runs it (headless, no viewer)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from selfex_marl.config import CreatureConfig
from selfex_marl.telemetry import TelemetryConfig, entities
from selfex_marl.telemetry.recorder import poses_per_step


def selfex(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "selfex_marl.cli", *args],
                          capture_output=True, text=True, timeout=300)


def test_run_with_rrd_records_the_run_and_its_messages(tmp_path, rrd_reader):
    path = tmp_path / "nested" / "run.rrd"
    result = selfex("--physics", "n_units=3", "run", "--intervals", "3", "--cache-dir", str(tmp_path / "cache"),
                    "--rrd", str(path))
    assert result.returncode == 0, result.stderr
    assert f"rerun {path}" in result.stdout
    recording = rrd_reader(path)
    assert recording.blueprints == 1
    assert recording.rows(entities.unit("unit_2")) == 1 + 6 * poses_per_step(CreatureConfig(n_units=3), TelemetryConfig())  # 25 poses per simulated second
    assert recording.rows(entities.concentration("unit_0")) == 3
    arrows = sum(len(row) for row in recording.column(entities.MESSAGES, "Arrows3D:vectors"))
    (ended,) = [row[0] for row in recording.column(entities.RUN_EVENTS, "TextLog:text")]
    assert arrows > 0 and f"{arrows} messages" in ended  # --rrd records the bus's traffic without --messages
    assert int(re.search(r"(\d+) messages", ended).group(1)) == arrows
    verify_with_rerun_cli(path)


def verify_with_rerun_cli(path: Path) -> None:
    """``rerun rrd verify``: the viewer's own loader reads every chunk and the blueprint."""
    rerun = Path(sys.executable).parent / "rerun"
    if not rerun.exists():
        pytest.skip("the rerun command is not installed beside this Python")
    checked = subprocess.run([str(rerun), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60,
                             env={**os.environ, "CI": "true"})  # CI=true: no analytics files under $HOME
    assert checked.returncode == 0, checked.stdout + checked.stderr


def test_run_refuses_an_unwritable_rrd_path_before_running(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = selfex("--physics", "n_units=3", "run", "--intervals", "3", "--cache-dir", str(tmp_path / "cache"),
                    "--rrd", str(blocker / "run.rrd"))
    assert result.returncode == 2
    assert "--rrd path" in result.stderr and "cannot be written" in result.stderr
    assert "pre-experiment" not in result.stdout and "interval" not in result.stdout  # nothing ran
    assert not (tmp_path / "cache").exists()
