"""``open_recording`` gives back, as arrays, what the run returned."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from selfex_marl.agents.link import IntervalReport
from selfex_marl.config import CreatureConfig
from selfex_marl.provenance import versions
from selfex_marl.runtime import run_episode
from selfex_marl.runtime.metrics import EpisodeMetrics
from selfex_marl.telemetry import NotARecordingError, RunRecorder, entities, open_recording

DOCS = Path(__file__).resolve().parents[2] / "docs" / "telemetry.md"


def test_a_real_run_reads_back_as_the_run_returned_it(recorded):
    result, recording = recorded.result, open_recording(recorded.recorder.path)
    metrics = result.metrics
    agents = metrics.agents
    assert recording.units == agents and recording.recording_id == recorded.recorder.recording_id
    assert recording.name == f"selfex seed {result.seed}"
    assert {k: recording.provenance[k] for k in ("mujoco", "numpy")} == versions()
    assert recording.provenance["git"] is None or "commit" in recording.provenance["git"]
    np.testing.assert_array_equal(recording.intervals, np.arange(metrics.intervals))
    np.testing.assert_array_equal(recording.energy_total, metrics.energy)
    np.testing.assert_array_equal(recording.avg_delta_s, metrics.avg_delta_s)
    np.testing.assert_array_equal(recording.delta_s, metrics.unit_delta_s)
    np.testing.assert_allclose(recording.energy, metrics.unit_energy, rtol=1e-12)  # P + N, summed back
    for agent in agents:
        matrix = recording.concentrations(agent)
        widths = [len(report[agent].concentrations) for report in result.reports]
        assert matrix.shape == (metrics.intervals, max(widths))
        for row, report, width in zip(matrix, result.reports, widths):
            np.testing.assert_array_equal(row[:width], report[agent].concentrations)  # float64: exact
            assert np.isnan(row[width:]).all()
        np.testing.assert_array_equal(recording.selected(agent), [r[agent].selected for r in result.reports])
        np.testing.assert_array_equal(recording.feedback(agent), [r[agent].feedback for r in result.reports])
    traffic = sorted(result.traffic, key=lambda message: message.interval)  # the recorder groups by interval
    assert recording.messages == [json.loads(json.dumps(message.to_dict())) for message in traffic]
    assert len(recording.messages) == len(result.traffic) > 0


def _report(concentrations: tuple[float, ...], selected: int, feedback: int) -> IntervalReport:
    return IntervalReport(selected=selected, feedback=feedback, concentrations=concentrations)


def test_an_antibody_added_by_a_mutation_is_a_new_column(tmp_path):
    """Three intervals written straight to the recorder: unit_1 gains antibody 2 in interval 1, unit_0 none."""
    config = CreatureConfig(n_units=2)
    history = [  # (unit_0, unit_1) concentrations per interval
        ((0.25, 0.75), (0.5, 0.125)),
        ((0.3, 0.7), (0.4, 0.1, 0.6)),
        ((0.2, 0.8), (0.3, 0.2, 0.9)),
    ]
    metrics = EpisodeMetrics(("unit_0", "unit_1"))
    with RunRecorder(tmp_path / "mutation.rrd", config, controller="selfex", seed=0) as recorder:
        for interval, (first, second) in enumerate(history):
            metrics.unit_energy.append([1.0, 2.0 + interval])
            metrics.unit_delta_s.append([0.1 * interval, 0.2])
            recorder.on_interval(interval, {"unit_0": _report(first, 1, 1),
                                            "unit_1": _report(second, interval, -1)}, metrics)
    recording = open_recording(tmp_path / "mutation.rrd")
    np.testing.assert_array_equal(recording.concentrations("unit_0"), [c[0] for c in history])
    np.testing.assert_array_equal(recording.concentrations("unit_1"),
                                  [[0.5, 0.125, np.nan], [0.4, 0.1, 0.6], [0.3, 0.2, 0.9]])
    np.testing.assert_array_equal(recording.selected("unit_1"), [0, 1, 2])
    np.testing.assert_array_equal(recording.feedback("unit_1"), [-1, -1, -1])
    np.testing.assert_array_equal(recording.energy_total, [3.0, 4.0, 5.0])
    np.testing.assert_array_equal(recording.delta_s, metrics.unit_delta_s)
    assert np.isnan(recording.energy).all()  # per-unit energy comes from steps, and none was recorded


@pytest.mark.parametrize("content", [None, b"", b"not a recording", "directory"])
def test_a_path_that_is_not_a_recording_is_named(tmp_path, content):
    path = tmp_path / "bad.rrd"
    if content == "directory":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(NotARecordingError, match="bad.rrd"):
        open_recording(path)


def test_another_applications_recording_is_refused(tmp_path):
    stream = rr.RecordingStream("someone_else")
    stream.save(tmp_path / "other.rrd")
    stream.log("/points", rr.Points3D([[0.0, 0.0, 0.0]]))
    stream.disconnect()
    with pytest.raises(NotARecordingError, match="someone_else"):
        open_recording(tmp_path / "other.rrd")


def test_a_unit_not_in_the_recording_or_a_pattern_run_is_named(tmp_path, recorded, recorder_run):
    recording = open_recording(recorded.recorder.path)
    with pytest.raises(KeyError, match="'unit_7' is not a unit .* unit_0, unit_1, unit_2"):
        recording.concentrations("unit_7")
    recorder_run(tmp_path / "type1.rrd", intervals=2, controller="Type1")
    pattern = open_recording(tmp_path / "type1.rrd")
    assert pattern.delta_s.shape == (2, 3) and pattern.messages == []
    with pytest.raises(KeyError, match="Type1 seed .* no immune state for unit_1"):
        pattern.selected("unit_1")


def test_the_docs_example_runs(recorded, capsys):
    (example,) = [block for block in re.findall(r"```python\n(.*?)```", DOCS.read_text(), re.S)
                  if "open_recording(" in block]
    assert "out/demo/selfex.rrd" in example
    exec(example.replace("out/demo/selfex.rrd", str(recorded.recorder.path)), {})
    assert "unit_2" in capsys.readouterr().out


def test_an_env_trained_policy_on_the_bus_is_drawn_and_read_back(tmp_path, rrd_reader, monkeypatch):
    """Its per-phase Signals: one arrow each, in the interval's row, lifted by phase, and back from the file."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "agents"))  # env_policies
    physics, controller = CreatureConfig(n_units=3, max_intervals=2, message_width=2), "env_policies:make_agents"
    path = tmp_path / "env_policy.rrd"
    with RunRecorder(path, physics, controller=controller, seed=0) as recorder:
        result = run_episode(controller, physics, 0, record_messages=True, observers=[recorder])
    assert len(result.traffic) == 2 * 2 * 4  # intervals x phases x (2 links x 2 ways)
    recording = open_recording(path)
    assert recording.messages == [json.loads(json.dumps(message.to_dict())) for message in result.traffic]
    assert {(m["type"], m["round"]) for m in recording.messages} == {("Signal", "P"), ("Signal", "N")}
    drawn = rrd_reader(path)
    origins = drawn.column(entities.MESSAGES, "Arrows3D:origins")
    assert [len(row) for row in origins] == [8, 8]  # one row per interval, one arrow per message
    heights = {m["round"]: [] for m in recording.messages}
    for row, interval in zip(origins, (0, 1)):
        for origin, message in zip(row, [m for m in recording.messages if m["interval"] == interval]):
            heights[message["round"]].append(origin[2])
    assert max(heights["P"]) < min(heights["N"])  # a phase's arrows do not hide the other's
    assert len({c for row in drawn.column(entities.MESSAGES, "Arrows3D:colors") for c in row}) == 1  # not SelfEx's
