"""The recording read back without a viewer: ids, blueprint, entities, rows, values."""

from __future__ import annotations

import numpy as np
import pytest
import rerun.blueprint as rrb

from selfex_marl.agents.link import IntervalReport
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.envs.creature_model import WALLS
from selfex_marl.envs.starts import StartCondition
from selfex_marl.messaging.messages import Stimulation, Suppression
from selfex_marl.runtime.metrics import EpisodeMetrics
from selfex_marl.telemetry import RunRecorder, TelemetryConfig, entities
from selfex_marl.telemetry.blueprint import LEGEND_ROOM, build_blueprint
from selfex_marl.telemetry.recorder import (
    STIMULATION_COLOUR,
    SUPPRESSION_COLOUR,
    heat_map,
    message_arrows,
    poses_per_step,
)

AGENTS = ("unit_0", "unit_1", "unit_2")


def test_recording_id_application_and_blueprint(recorded):
    recording = recorded.recording
    assert recording.recording_id == recorded.recorder.recording_id
    assert recording.application_id == entities.APPLICATION_ID
    assert recording.blueprints == 1


EVENT_ENTITIES = {entities.MUTATIONS, entities.WALL_CONTACT_EVENTS}
"""Logged only when a mutation or a new wall contact happens (tested on purpose below)."""


def test_entity_set(recorded):
    expected = {
        entities.WORLD, *(entities.arena_geom(g) for g in ("floor", *WALLS)),
        *(entities.unit(a) for a in AGENTS), entities.CENTRE_OF_MASS, entities.TRAJECTORY, entities.MESSAGES,
        entities.PERTURBATION_ARROWS, entities.CONFIG, entities.ENERGY_TOTAL, entities.AVG_DELTA_S,
        entities.UNIT_ENERGY, entities.UNIT_DELTA_S, entities.WALL_CONTACTS,
        *(f(a) for a in AGENTS for f in (entities.concentration, entities.selected, entities.feedback)),
        entities.IMMUNE_HEAT_MAP, entities.IMMUNE_COLOUR_SCALE, entities.PERTURBATIONS, entities.RUN_EVENTS,
    }
    found = recorded.recording.entities - {"/__properties", f"/__properties/{entities.PROVENANCE}"}
    assert found - EVENT_ENTITIES == expected


def test_a_mutation_and_a_wall_contact_are_logged_when_they_happen(tmp_path, rrd_reader):
    """Built on purpose: the chain starts pressed into the east wall, and a report carries an α mutation."""
    physics = CreatureConfig(n_units=3)
    env = CreatureEnv(physics)
    end = (physics.n_units - 1) / 2 * (physics.cube_edge + physics.gap) + physics.cube_edge / 2  # centre to end face
    reach = physics.arena_half - end + 0.01 * physics.cube_edge  # the end face 1% of an edge into the wall
    env.reset(seed=0, options={"start": StartCondition(shift=(reach / physics.cube_edge, 0.0))})
    metrics = EpisodeMetrics(AGENTS)
    mutated = IntervalReport(selected=0, feedback=1, concentrations=(0.5, 0.5, 0.1), alpha=True, new_ids=(2,),
                             alpha_parents=(0, 1), new_actions=(((1.0, 0.0, 0.0), (0.0, 0.0, 0.0)),))
    with RunRecorder(tmp_path / "events.rrd", physics, controller="selfex", seed=0) as recorder:
        recorder.on_reset(env)
        zero = {agent: np.zeros(3, dtype=np.float32) for agent in env.agents}
        _, _, _, _, infos = env.step(zero)
        recorder.on_step(env, infos)
        _, _, _, _, infos = env.step(zero)
        recorder.on_step(env, infos)
        metrics.unit_energy.append([0.0] * 3)
        metrics.unit_delta_s.append([0.0] * 3)
        recorder.on_interval(0, {"unit_0": mutated}, metrics)
    env.close()
    recording = rrd_reader(tmp_path / "events.rrd")
    assert EVENT_ENTITIES <= recording.entities
    contacts = [row[0] for row in recording.column(entities.WALL_CONTACT_EVENTS, "TextLog:text")]
    assert any(text.startswith(f"unit_{physics.n_units - 1} touches") for text in contacts), contacts
    (mutation,) = recording.column(entities.MUTATIONS, "TextLog:text")
    assert mutation[0].startswith("unit_0 α mutation in interval 0: tied antibodies [0, 1] -> antibody 2")


def test_row_counts(recorded):
    recording, result, probe = recorded.recording, recorded.result, recorded.probe
    steps, intervals = probe.steps, result.metrics.intervals
    assert (steps, intervals) == (2 * 12, 12) and result.failure is None
    for agent in AGENTS:
        assert recording.rows(entities.unit(agent)) == steps + 1  # reset, then every step
        for entity in (entities.concentration(agent), entities.selected(agent), entities.feedback(agent)):
            assert recording.rows(entity) == intervals
    assert recording.rows(entities.IMMUNE_HEAT_MAP) == intervals
    assert recording.rows(entities.CENTRE_OF_MASS) == steps + 1
    for entity in (entities.UNIT_ENERGY, entities.WALL_CONTACTS, entities.PERTURBATION_ARROWS):
        assert recording.rows(entity) == steps
    for entity in (entities.ENERGY_TOTAL, entities.AVG_DELTA_S, entities.UNIT_DELTA_S):
        assert recording.rows(entity) == intervals
    assert recording.rows(entities.RUN_EVENTS) == 1
    assert recording.rows(entities.PERTURBATIONS) == probe.perturbations > 0


def test_last_pose_equals_the_simulator(recorded):
    recording, probe = recorded.recording, recorded.probe
    for i, agent in enumerate(AGENTS):
        translation = recording.column(entities.unit(agent), "Transform3D:translation")[-1][0]
        quaternion = recording.column(entities.unit(agent), "Transform3D:quaternion")[-1][0]
        np.testing.assert_allclose(translation, probe.final_xpos[i], atol=1e-5)
        w, x, y, z = probe.final_xquat[i]
        np.testing.assert_allclose(quaternion, [x, y, z, w], atol=1e-5)  # rerun is xyzw, MuJoCo wxyz
        np.testing.assert_allclose(translation, recorded.result.positions[-1][i], atol=1e-5)


def test_metrics_match_the_result(recorded):
    recording, metrics = recorded.recording, recorded.result.metrics
    energy = [row[0] for row in recording.column(entities.ENERGY_TOTAL, "Scalars:scalars")]
    avg = [row[0] for row in recording.column(entities.AVG_DELTA_S, "Scalars:scalars")]
    np.testing.assert_allclose(energy, metrics.energy)
    np.testing.assert_allclose(avg, metrics.avg_delta_s)
    np.testing.assert_allclose(recording.column(entities.UNIT_DELTA_S, "Scalars:scalars"), metrics.unit_delta_s)


def test_immune_state_matches_the_reports(recorded):
    recording, reports = recorded.recording, recorded.result.reports
    for agent in AGENTS:
        bars = [row[0] for row in recording.column(entities.concentration(agent), "BarChart:values")]
        assert [bar["shape"] for bar in bars] == [[len(r[agent].concentrations)] for r in reports]
        np.testing.assert_allclose(bars[-1]["buffer"], reports[-1][agent].concentrations, rtol=1e-6)  # float32
        selected = [row[0] for row in recording.column(entities.selected(agent), "Scalars:scalars")]
        assert selected == [r[agent].selected for r in reports]
        feedback = [row[0] for row in recording.column(entities.feedback(agent), "Scalars:scalars")]
        assert feedback == [r[agent].feedback for r in reports]


def test_heat_map_holds_every_units_concentrations(recorded):
    recording, reports = recorded.recording, recorded.result.reports
    maps = [row[0] for row in recording.column(entities.IMMUNE_HEAT_MAP, "Tensor:data")]
    for tensor, row in zip(maps, reports):
        width = max(len(row[agent].concentrations) for agent in AGENTS)
        assert tensor["shape"] == [len(AGENTS), width] and tensor["names"] == ["unit", "antibody"]
    matrix = np.reshape(maps[-1]["buffer"], maps[-1]["shape"])
    for i, agent in enumerate(AGENTS):  # row i = unit i, zero-padded past its last antibody
        values = reports[-1][agent].concentrations
        np.testing.assert_allclose(matrix[i, :len(values)], values, rtol=1e-6)
        assert not matrix[i, len(values):].any()
    assert len({len(r[a].concentrations) for r in reports for a in AGENTS}) > 1  # mutations grew the vectors


def test_heat_map_pads_short_rows():
    np.testing.assert_array_equal(heat_map([[0.5, 0.25], [0.125, 0.375, 0.75], ()]),  # exact in float32
                                  [[0.5, 0.25, 0.0], [0.125, 0.375, 0.75], [0.0, 0.0, 0.0]])


def test_blueprint_frames_the_creature_and_fits_the_views():
    blueprint = build_blueprint(AGENTS, length=3.3, duration=24.0)
    (left, right) = blueprint.root_container.contents
    camera = left.contents[0]
    assert isinstance(camera, rrb.Spatial3DView) and camera.origin == entities.WORLD
    eye = camera.properties["EyeControls3D"]
    assert eye.tracking_entity.as_arrow_array().to_pylist() == [entities.CENTRE_OF_MASS]
    assert np.linalg.norm(eye.position.as_arrow_array().to_pylist()[0]) > 3.3  # back far enough for the chain
    measures, immune, tabs = right.contents
    heat_map, scale = immune.contents
    assert (heat_map.origin, scale.origin) == (entities.IMMUNE_HEAT_MAP, entities.IMMUNE_COLOUR_SCALE)
    assert "unit_0 (top)" in heat_map.name and "antibody" in heat_map.name
    assert [tab.name for tab in tabs.contents] == list(AGENTS)
    assert isinstance(tabs.contents[0].contents[0], rrb.BarChartView)
    assert build_blueprint(AGENTS, length=3.3, immune=False).root_container.contents[1].contents[1].origin == \
        entities.UNIT_DELTA_S


def view_range_end(view: rrb.TimeSeriesView) -> float:
    """Where a plot's x axis ends (s)."""
    (time_range,) = view.properties["TimeAxis"].view_range.as_arrow_array().to_pylist()
    return time_range["end"] / 1e9


def test_blueprint_opens_on_the_whole_run_with_legends_past_its_end():
    blueprint = build_blueprint(AGENTS, length=3.3, immune=False, duration=24.0)
    assert blueprint.time_panel.play_state == "following"  # the cursor at the run's end once the file is loaded
    measures, unit_delta_s, unit_energy = blueprint.root_container.contents[1].contents
    assert [view_range_end(view) for view in measures.contents] == [24.0, 24.0]
    for view in (unit_delta_s, unit_energy):  # room past the run's end for the legend in the top right
        assert view_range_end(view) == pytest.approx(24.0 * (1 + LEGEND_ROOM))
        assert view.properties["PlotLegend"].corner.as_arrow_array().to_pylist() == [2]  # RightTop


def test_heat_map_colours_span_zero_to_one_with_its_scale(recorded):
    static = recorded.recording.static
    assert static[entities.IMMUNE_HEAT_MAP][-1].column("Tensor:value_range").to_pylist() == [[[0.0, 1.0]]]
    (scale,) = static[entities.IMMUNE_COLOUR_SCALE][-1].column("Tensor:data").to_pylist()[0]
    assert scale["names"] == ["concentration"]
    np.testing.assert_allclose(scale["buffer"], np.linspace(0.0, 1.0, 101), rtol=1e-6)


def test_mutation_events_are_logged(recorded):
    mutations = recorded.result.mutations
    assert mutations["alpha"] > 0 and mutations["beta"] > 0  # this seed mutates: the check below means something
    texts = [row[0] for row in recorded.recording.column(entities.MUTATIONS, "TextLog:text")]
    assert len(texts) == mutations["alpha"] + mutations["beta"]
    assert sum("α mutation" in t for t in texts) == mutations["alpha"]
    first = next((agent, r) for row in recorded.result.reports for agent, r in row.items() if r.alpha)
    assert any(t.startswith(f"{first[0]} α mutation") and f"antibody {first[1].new_ids[0]}" in t for t in texts)


def test_wall_contacts_match_the_simulator(recorded):
    counts = [row[0] for row in recorded.recording.column(entities.WALL_CONTACTS, "Scalars:scalars")]
    assert counts == recorded.probe.wall_contacts
    assert sum(counts) > 0  # the small arena makes the creature touch a wall
    assert recorded.recording.rows(entities.WALL_CONTACT_EVENTS) >= 1


def test_one_arrow_per_message(recorded):
    traffic = recorded.result.traffic
    assert len(traffic) > 0
    vectors = recorded.recording.column(entities.MESSAGES, "Arrows3D:vectors")
    assert sum(len(row) for row in vectors) == len(traffic)
    assert len(vectors) == recorded.result.metrics.intervals  # one row per interval end
    colours = [c for row in recorded.recording.column(entities.MESSAGES, "Arrows3D:colors") for c in row]
    stimulations = sum(isinstance(m, Stimulation) for m in traffic)
    assert 0 < stimulations < len(traffic)
    assert len(set(colours)) == 2


def test_static_scene_and_config(recorded):
    static = recorded.recording.static
    boxes = static[entities.unit("unit_1")][0].column("Boxes3D:half_sizes").to_pylist()
    assert boxes == [[[0.5, 0.5, 0.5]]]  # MuJoCo's size is already a half size
    wall = static[entities.arena_geom("wall_east")][0]
    assert wall.column("Boxes3D:centers").to_pylist() == [[[3.5, 0.0, 1.0]]]  # arena/2 + half the thickness
    assert wall.column("Boxes3D:half_sizes").to_pylist() == [[[0.5, 4.0, 1.0]]]
    assert "ViewCoordinates:xyz" in static[entities.WORLD][0].schema.names
    text = static[entities.CONFIG][-1].column("TextDocument:text").to_pylist()[-1][0]  # the last row logged wins
    assert '"n_units": 3' in text and '"max_intervals": 12' in text and "SelfExConfig" in text
    strip = static[entities.TRAJECTORY][0].column("LineStrips3D:strips").to_pylist()[0][0]
    assert len(strip) == recorded.probe.steps + 1


def test_timelines_are_consistent(recorded):
    (batch, *_) = recorded.recording.temporal[entities.unit("unit_0")]
    sim_time = batch.column("sim_time").cast("int64").to_numpy() / 1e9
    phase = batch.column("phase").to_numpy()
    np.testing.assert_allclose(sim_time, phase * 1.0)  # sim_time == phase * t_eval / 2, t_eval = 2 s
    interval = batch.column("interval").to_numpy()
    assert list(interval) == [0] + [k // 2 for k in range(len(interval) - 1)]  # reset, then each step's interval


def test_pose_every_logs_fewer_poses_and_always_the_last(tmp_path, recorder_run, rrd_reader, probe_class):
    probe = probe_class()
    result, _ = recorder_run(tmp_path / "sparse.rrd", intervals=5, settings=TelemetryConfig(pose_every=4, pose_rate=0.0),
                             observers=[probe])
    recording = rrd_reader(tmp_path / "sparse.rrd")
    phases = sorted(p for b in recording.temporal[entities.unit("unit_2")] for p in b.column("phase").to_pylist())
    assert phases == [0, 4, 8, 10]  # reset, every 4th step, and the last of 10 steps
    translation = recording.column(entities.unit("unit_2"), "Transform3D:translation")[-1][0]
    np.testing.assert_allclose(translation, probe.final_xpos[2], atol=1e-5)
    assert recording.rows(entities.UNIT_ENERGY) == 10  # per-step measures are not thinned


def test_poses_inside_each_phase_at_the_pose_rate_without_changing_the_physics(
        tmp_path, recorder_run, rrd_reader, probe_class):
    settings = TelemetryConfig(pose_rate=25.0)
    smooth_probe, plain_probe = probe_class(), probe_class()
    recorder_run(tmp_path / "smooth.rrd", intervals=2, settings=settings, observers=[smooth_probe])
    recorder_run(tmp_path / "plain.rrd", intervals=2, settings=TelemetryConfig(pose_rate=0.0), observers=[plain_probe])
    assert smooth_probe.final_xpos.tobytes() == plain_probe.final_xpos.tobytes()  # the hook changed no physics
    recording = rrd_reader(tmp_path / "smooth.rrd")
    per_step = poses_per_step(CreatureConfig(n_units=3), settings)
    assert per_step == 25  # 200 steps of 5 ms per phase, a pose every 8
    assert recording.rows(entities.unit("unit_1")) == 1 + 4 * per_step
    times = recording.column(entities.unit("unit_1"), "Transform3D:translation", timeline="sim_time")
    assert len(times) == 1 + 4 * per_step
    translation = recording.column(entities.unit("unit_1"), "Transform3D:translation")[-1][0]
    np.testing.assert_allclose(translation, smooth_probe.final_xpos[1], atol=1e-5)


def test_small_flushes_give_the_same_rows(tmp_path, recorder_run, rrd_reader):
    result, _ = recorder_run(tmp_path / "flushy.rrd", intervals=4, settings=TelemetryConfig(flush_every=3, pose_rate=0.0))
    recording = rrd_reader(tmp_path / "flushy.rrd")
    assert recording.rows(entities.unit("unit_0")) == 9
    assert recording.rows(entities.UNIT_ENERGY) == 8
    assert recording.rows(entities.ENERGY_TOTAL) == 4
    assert sum(len(r) for r in recording.column(entities.MESSAGES, "Arrows3D:vectors")) == len(result.traffic)


def test_pattern_run_has_no_immune_entities(tmp_path, recorder_run, rrd_reader):
    result, _ = recorder_run(tmp_path / "pattern.rrd", intervals=2, controller="Type1")
    recording = rrd_reader(tmp_path / "pattern.rrd")
    assert not any(e.startswith(entities.IMMUNE) for e in recording.entities)
    assert entities.MESSAGES not in recording.entities and not result.traffic
    assert recording.rows(entities.ENERGY_TOTAL) == 2


def test_message_arrows_colour_and_separate_the_messages():
    positions = np.array([[0.0, 0.0, 0.5], [1.2, 0.0, 0.5]])
    index = {"unit_0": 0, "unit_1": 1}
    stim = Stimulation("unit_0", "unit_1", 3, "signal", antibody=1, antibody_count=10)
    back = Stimulation("unit_1", "unit_0", 3, "signal", antibody=2, antibody_count=10)
    supp = Suppression("unit_0", "unit_1", 3, "amounts", amounts=(0.1,) * 10)
    origins, vectors, colours = message_arrows([stim, back, supp], positions, index, edge=1.0)
    np.testing.assert_allclose(vectors[0], [0.72, 0.0, 0.0])  # towards the receiver
    np.testing.assert_allclose(vectors[1], -vectors[0])
    assert origins[0][1] != origins[1][1]  # opposite directions on opposite sides
    assert origins[2][2] > origins[0][2]  # the amounts round above the signal round
    assert [tuple(c) for c in colours] == [STIMULATION_COLOUR, STIMULATION_COLOUR, SUPPRESSION_COLOUR]


@pytest.mark.parametrize("field, value", [("pose_every", 0), ("flush_every", 1.5), ("messages", "yes")])
def test_telemetry_config_is_validated(field, value):
    with pytest.raises(ValueError, match=field):
        TelemetryConfig(**{field: value})
