"""A run that fails, is interrupted or cannot write still leaves a complete file, or none."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from selfex_marl.agents.link import EndInterval
from selfex_marl.agents.unit_agents import PatternFactory
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime import EpisodeObserver, EpisodeRunner, InProcessPool
from selfex_marl.telemetry import RunRecorder, TelemetryConfig, entities
from selfex_marl.telemetry.recorder import poses_per_step


class RaiseAt(EpisodeObserver):
    """Raises ``error`` at the end of interval ``at``."""

    def __init__(self, at: int, error: BaseException) -> None:
        self.at, self.error = at, error

    def on_interval(self, interval, reports, metrics) -> None:
        if interval == self.at:
            raise self.error


def _run_events(recording) -> list[str]:
    return [row[0] for row in recording.column(entities.RUN_EVENTS, "TextLog:text")]


@pytest.mark.parametrize("error", [RuntimeError("observer broke"), KeyboardInterrupt()])
def test_an_exception_mid_run_leaves_a_readable_file(tmp_path, recorder_run, rrd_reader, error):
    path = tmp_path / "broken.rrd"
    with pytest.raises(type(error)):
        recorder_run(path, intervals=10, observers=[RaiseAt(2, error)])
    recording = rrd_reader(path)  # has its footer: RrdReader would warn of a legacy file otherwise
    assert recording.rows(entities.unit("unit_0")) == 1 + 6  # reset and the 6 steps of intervals 0-2
    assert recording.rows(entities.ENERGY_TOTAL) == 3
    assert recording.rows(entities.MESSAGES) == 3  # the bus's traffic up to the failure
    (text,) = _run_events(recording)
    assert text.startswith("run aborted: ") and ("Ctrl-C" in text if isinstance(error, KeyboardInterrupt)
                                                  else "observer broke" in text)
    assert entities.TRAJECTORY in recording.static


def test_a_failing_agent_is_recorded(tmp_path, rrd_reader):
    config = CreatureConfig(n_units=3, max_intervals=6)
    env = CreatureEnv(config)
    pool = InProcessPool.from_factory(PatternFactory("Type1"), env.possible_agents, 0, {})
    agents = pool.agents

    async def broken_end_interval(command: EndInterval):
        if command.interval == 1:
            raise ValueError("unit_1 gave up")
        return await type(agents["unit_1"]).end_interval(agents["unit_1"], command)

    agents["unit_1"].end_interval = broken_end_interval
    path = tmp_path / "failed.rrd"
    with RunRecorder(path, config, controller="Type1", seed=0) as recorder:
        result = EpisodeRunner(env, pool, observers=[recorder]).run("Type1", 0)
    assert "unit_1" in result.failure
    recording = rrd_reader(path)
    (text,) = _run_events(recording)
    assert text.startswith("run stopped early: agent unit_1 failed")
    assert recording.rows(entities.unit("unit_2")) == 1 + 4 * poses_per_step(config, TelemetryConfig())


@pytest.mark.parametrize(("sig", "status", "reason"), [
    (signal.SIGINT, 130, "interrupted (Ctrl-C)"),
    (signal.SIGTERM, 143, "terminated (SIGTERM)"),  # what timeout, Docker and systemd send
])
def test_ctrl_c_or_sigterm_on_the_command_line_leaves_a_readable_file(tmp_path, rrd_reader, sig, status, reason):
    path = tmp_path / "interrupted.rrd"
    process = subprocess.Popen(
        [sys.executable, "-m", "selfex_marl.cli", "--physics", "n_units=3", "run",
         "--controller", "Type2", "--intervals", "100000", "--rrd", str(path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # a background shell may ignore SIGINT
    )
    try:
        for line in process.stdout:
            if line.startswith("interval    3"):
                break
        process.send_signal(sig)
        _, stderr = process.communicate(timeout=30)
    finally:
        process.kill()
    assert process.returncode == status, stderr
    recording = rrd_reader(path)
    (text,) = _run_events(recording)
    assert text.startswith(f"run aborted: {reason}")
    assert recording.rows(entities.ENERGY_TOTAL) >= 3  # intervals 0-2 at least (3 was printed as the signal came)


def test_an_unwritable_path_is_refused_before_anything_runs(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError, match="cannot be written"):
        RunRecorder(blocker / "run.rrd", CreatureConfig(n_units=3), controller="Type1", seed=0)
    with pytest.raises(IsADirectoryError):
        RunRecorder(tmp_path, CreatureConfig(n_units=3), controller="Type1", seed=0)


def test_rerun_off_is_an_error_not_an_empty_file(tmp_path, monkeypatch):
    monkeypatch.setenv("RERUN", "off")
    with pytest.raises(OSError, match="RERUN=off"):
        RunRecorder(tmp_path / "off.rrd", CreatureConfig(n_units=3), controller="Type1", seed=0)


def test_the_env_must_match_the_config(tmp_path):
    recorder = RunRecorder(tmp_path / "x.rrd", CreatureConfig(n_units=4), controller="Type1", seed=0)
    with recorder, pytest.raises(ValueError, match="agents"):
        recorder.on_reset(CreatureEnv(CreatureConfig(n_units=3)))
