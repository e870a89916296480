"""A small recorded SelfEx run, and a reader of ``.rrd`` files that needs no viewer."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import mujoco
import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.pre_experiment import (
    PreExperimentConfig,
    run_pre_experiment,
)
from selfex_marl.runtime import EpisodeObserver, EpisodeResult, run_episode
from selfex_marl.telemetry import RunRecorder, TelemetryConfig

SELFEX = SelfExConfig(  # 2 x 5 patterns: cheap to seed; a wide tie tolerance and a small K_a make α and β
    n_antibodies=10, antibodies_per_pattern=2, tie_tolerance=0.05, k_a=1.0,  # happen whatever the physics
)
PHYSICS = CreatureConfig(  # a lively creature (strong forces, no drag) in a small arena: walls get hit
    n_units=3, arena_size=6.0, perturbation_probability=0.3,
    force_scale=20.0, friction=0.6, floor_friction=0.6, joint_damping=0.5, viscosity=0.0,
)
INTERVALS = 12
SEED = 3  # with the frozen physics this seed's run has α and β mutations (seed 0's has none)


@dataclass
class Recording:
    """Every chunk of one ``.rrd`` file, grouped by entity."""

    path: Path
    recording_id: str
    application_id: str
    blueprints: int
    temporal: dict[str, list[pa.RecordBatch]] = field(default_factory=dict)
    static: dict[str, list[pa.RecordBatch]] = field(default_factory=dict)

    @property
    def entities(self) -> set[str]:
        return set(self.temporal) | set(self.static)

    def rows(self, entity: str) -> int:
        """Temporal rows of ``entity``, summed over its chunks."""
        return sum(batch.num_rows for batch in self.temporal.get(entity, []))

    def column(self, entity: str, name: str, timeline: str = "sim_time") -> list:
        """Every temporal row's value of column ``name``, sorted by ``timeline``."""
        rows = []
        for batch in self.temporal.get(entity, []):
            times = batch.column(timeline).cast(pa.int64()).to_pylist()
            rows += zip(times, batch.column(name).to_pylist())
        return [value for _, value in sorted(rows, key=lambda row: row[0])]


def read_recording(path: Path) -> Recording:
    """Reads ``path`` back without a viewer (``rerun.chunk.RrdReader``)."""
    reader = RrdReader(path)
    (store,) = reader.recordings()
    recording = Recording(path, store.recording_id, store.application_id, len(reader.blueprints()))
    temporal, static = defaultdict(list), defaultdict(list)
    for chunk in reader.stream():
        (static if chunk.is_static else temporal)[chunk.entity_path].append(chunk.to_record_batch())
    recording.temporal, recording.static = dict(temporal), dict(static)
    return recording


class Probe(EpisodeObserver):
    """What the simulator says, read independently of the recorder (by geom names)."""

    def __init__(self) -> None:
        self.steps = 0
        self.wall_contacts: list[int] = []
        self.perturbations = 0
        self.final_xpos: np.ndarray | None = None
        self.final_xquat: np.ndarray | None = None

    def on_step(self, env, infos) -> None:
        self.steps += 1
        count = 0
        for contact in env.data.contact:
            names = [mujoco.mj_id2name(env.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in contact.geom]
            kinds = sorted(name.split("_")[0] for name in names)
            count += kinds == ["unit", "wall"] and contact.exclude == 0
        self.wall_contacts.append(count)
        self.perturbations += sum("perturbation" in info for info in infos.values())
        self.final_xpos, self.final_xquat = env.data.xpos[1:].copy(), env.data.xquat[1:].copy()


@pytest.fixture(scope="session")
def repertoires(tmp_path_factory):
    pre = run_pre_experiment(
        PHYSICS, SELFEX, settings=PreExperimentConfig(intervals_per_pattern=10),
        cache_dir=tmp_path_factory.mktemp("pre"),
    )
    return pre.repertoires


@dataclass
class RecordedRun:
    result: EpisodeResult
    recorder: RunRecorder
    probe: Probe
    recording: Recording


def record_run(path: Path, repertoires, *, intervals: int = INTERVALS, settings: TelemetryConfig | None = None,
               observers=(), controller: str = "selfex", physics: CreatureConfig = PHYSICS):
    """Runs and records one small episode; returns ``(result, recorder)``.

    Poses only at step ends unless ``settings`` says otherwise, so counts are per step.
    """
    settings = settings or TelemetryConfig(pose_rate=0.0)
    options = {"selfex": SELFEX, "repertoires": repertoires} if controller == "selfex" else {}
    with RunRecorder(path, physics, controller=controller, seed=SEED, options=options,
                     settings=settings) as recorder:
        result = run_episode(controller, replace(physics, max_intervals=intervals), SEED, options=options,
                             record_messages=True, observers=[recorder, *observers])
    return result, recorder


@pytest.fixture(scope="session")
def recorded(tmp_path_factory, repertoires) -> RecordedRun:
    """A 12-interval SelfEx run of 3 cubes with perturbations, recorded with the defaults."""
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    probe = Probe()
    result, recorder = record_run(path, repertoires, observers=[probe])
    return RecordedRun(result, recorder, probe, read_recording(path))


@pytest.fixture(scope="session")
def rrd_reader():
    """:func:`read_recording`, for tests that write their own file."""
    return read_recording


@pytest.fixture(scope="session")
def recorder_run(repertoires):
    """:func:`record_run` with the session's repertoires."""
    return lambda path, **kwargs: record_run(path, repertoires, **kwargs)


@pytest.fixture(scope="session")
def probe_class():
    return Probe
