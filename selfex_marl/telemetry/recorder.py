"""Records one run into a rerun ``.rrd`` file, to inspect afterwards with ``rerun PATH``.

:class:`RunRecorder` is an :class:`~selfex_marl.runtime.runner.EpisodeObserver` with its
own ``rerun.RecordingStream`` (never the global one) saving to one file. Use it as a
context manager around the run: the file is flushed and closed on the way out, so an
exception or Ctrl-C still leaves a complete, readable recording::

    with RunRecorder("run.rrd", physics, controller="selfex", seed=0, options=options) as recorder:
        result = run_episode("selfex", physics, 0, options=options, record_messages=True, observers=[recorder])

Rate. Poses are logged at the end of every step (one clock phase, 1 s by default) and,
for smooth playback, ``TelemetryConfig.pose_rate`` times per simulated second inside each
phase (default 25), through the env's substep hook (:meth:`CreatureEnv.set_substep_hook`),
which leaves the physics unchanged. Wall contacts and the other per-step data are
sampled at the end of each step.

Cost. Rows are buffered in numpy-friendly lists and sent every
``TelemetryConfig.flush_every`` steps with ``send_columns`` (one ``rr.log`` costs about
80 µs; a whole column costs about the same). ``docs/telemetry.md`` lists every entity.
"""

from __future__ import annotations

import json
import uuid
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import rerun as rr
from rerun.components import ColorBatch, TensorData, TensorDataBatch
from numpy.typing import NDArray

from selfex_marl.agents.controller import IMMUNE_STATE
from selfex_marl.agents.link import IntervalReport
from selfex_marl.config import CreatureConfig, check_fields
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.envs.creature_model import WALLS, unit_name
from selfex_marl.messaging.messages import Message, Stimulation, Suppression
from selfex_marl.processes import describe
from selfex_marl.provenance import provenance
from selfex_marl.runtime import EpisodeObserver, EpisodeResult
from selfex_marl.runtime.io import ensure_writable
from selfex_marl.runtime.metrics import EpisodeMetrics
from selfex_marl.runtime.registry import resolve_controller
from selfex_marl.telemetry import entities
from selfex_marl.telemetry.blueprint import recording_blueprint
from selfex_marl.telemetry.scene import log_scene, wxyz_to_xyzw

STIMULATION_COLOUR = (40, 180, 70)
SUPPRESSION_COLOUR = (220, 50, 50)
OTHER_MESSAGE_COLOUR = (70, 130, 220)
"""Arrows of another controller's message types (docs/controllers.md)."""
BAR_COLOUR = (90, 160, 230)
CENTRE_COLOUR = (250, 170, 30)
"""The creature's centre of mass and its path."""
CONCENTRATION_RANGE = (0.0, 1.0)
"""Concentrations are squashed into (0, 1): the heat map's colours span this range in every interval."""
_FEEDBACK_COLOURS = {1: STIMULATION_COLOUR, -1: SUPPRESSION_COLOUR, 0: (150, 150, 150)}


@dataclass(frozen=True)
class TelemetryConfig:
    """What the recorder logs, and how often it sends."""

    pose_every: int = 1
    """Log the cubes' poses at the end of every this many steps (one step = one clock
    phase, ``t_eval / 2`` = 1 s by default). The last step's pose is always logged."""
    pose_rate: float = 25.0
    """Poses per simulated second *inside* each phase, read through the env's substep
    hook (the physics is unchanged), for smooth playback; 0 = only at step ends."""
    flush_every: int = 200
    """Steps between two batches sent with ``send_columns``; ``close`` sends the rest."""
    messages: bool = True
    """Log the run's messages (``result.traffic``) as arrows between the cubes."""

    def __post_init__(self) -> None:
        check_fields(self, {"pose_every": ("int", 1, None), "flush_every": ("int", 1, None),
                            "pose_rate": ("float", 0.0, None)})
        if not isinstance(self.messages, bool):
            raise ValueError(f"messages must be a bool, got {self.messages!r}")


class _Rows:
    """Rows of one stream waiting for ``send_columns``: the three timelines and one list per field."""

    def __init__(self, *fields: str) -> None:
        self.time: list[float] = []
        self.phase: list[int] = []
        self.interval: list[int] = []
        self.fields: dict[str, list[Any]] = {name: [] for name in fields}

    def add(self, time: float, phase: int, interval: int, **values: Any) -> None:
        self.time.append(time)
        self.phase.append(phase)
        self.interval.append(interval)
        for name, value in values.items():
            self.fields[name].append(value)

    def __len__(self) -> int:
        return len(self.time)

    def indexes(self) -> list[rr.TimeColumn]:
        return [
            rr.TimeColumn(entities.SIM_TIME, duration=np.asarray(self.time, dtype=np.float64)),
            rr.TimeColumn(entities.PHASE, sequence=np.asarray(self.phase, dtype=np.int64)),
            rr.TimeColumn(entities.INTERVAL, sequence=np.asarray(self.interval, dtype=np.int64)),
        ]

    def clear(self) -> None:
        self.time.clear()
        self.phase.clear()
        self.interval.clear()
        for values in self.fields.values():
            values.clear()


def substep_every(physics: CreatureConfig, settings: TelemetryConfig) -> int | None:
    """Physics steps between two poses inside a phase, or None when poses come only at step ends."""
    if settings.pose_rate <= 0:
        return None
    every = max(1, round(1.0 / (settings.pose_rate * physics.timestep)))
    return every if every < physics.steps_per_phase else None


def poses_per_step(physics: CreatureConfig, settings: TelemetryConfig) -> int:
    """How many poses one step logs: one per chunk of physics between substep hooks."""
    every = substep_every(physics, settings)
    return 1 if every is None else -(-physics.steps_per_phase // every)


def message_arrows(
    messages: Sequence[Message], positions: NDArray[np.float64], index: dict[str, int], edge: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.uint8]]:
    """Returns one arrow per message, from the sender's cube towards the receiver's.

    Arrows float above the cubes (the first round of an interval lower: SelfEx's signal
    round, a ``Signal`` sent in phase P; the later one higher) and are shifted to the right of their direction (stimulation nearer, suppression
    further), so messages between the same two cubes do not overlap.

    Args:
        messages: the messages to draw.
        positions: each cube's centre (n, 3) when they were sent.
        index: agent id -> row of ``positions``.
        edge: the cube edge, the unit of the offsets.

    Returns:
        ``(origins, vectors, colours)``, each with one row per message.
    """
    up = np.array([0.0, 0.0, 1.0])
    senders = np.array([index[m.sender] for m in messages], dtype=np.int64)
    receivers = np.array([index[m.receiver] for m in messages], dtype=np.int64)
    stimulation = np.array([isinstance(m, Stimulation) for m in messages], dtype=bool)
    first = np.array([getattr(m, "round", None) in ("signal", "P") for m in messages], dtype=bool)
    start = positions[senders]
    along = positions[receivers] - start
    side = np.cross(along, up)
    norm = np.linalg.norm(side, axis=1, keepdims=True)
    side = np.where(norm > 1e-9, side / np.maximum(norm, 1e-12), np.array([0.0, 1.0, 0.0]))
    lift = edge * np.where(first, 0.8, 1.1)[:, None]
    shift = edge * np.where(stimulation, 0.12, 0.28)[:, None]
    origins = start + 0.2 * along + shift * side + lift * up
    vectors = 0.6 * along
    suppression = np.array([isinstance(m, Suppression) for m in messages], dtype=bool)
    colours = np.where(stimulation[:, None], STIMULATION_COLOUR,
                       np.where(suppression[:, None], SUPPRESSION_COLOUR, OTHER_MESSAGE_COLOUR)).astype(np.uint8)
    return origins, vectors, colours


def heat_map(concentrations: Sequence[Sequence[float]]) -> NDArray[np.float32]:
    """Every unit's concentrations as one matrix: row = unit, column = antibody id, 0 where a unit has none.

    float32: a picture needs no more (each unit's bar chart holds the exact float64 values).
    """
    matrix = np.zeros((len(concentrations), max(len(c) for c in concentrations)), dtype=np.float32)
    for row, values in zip(matrix, concentrations):
        row[:len(values)] = values
    return matrix


def _vector(values: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:+.2f}" for v in values) + ")"


def check_rerun_enabled() -> None:
    """Refuses to record when rerun logging is disabled (``RERUN=off`` would silently write nothing).

    Raises:
        OSError: saying so; ``selfex run --rrd`` calls it before any work.
    """
    if not rr.RecordingStream(entities.APPLICATION_ID).is_enabled():
        raise OSError("--rrd cannot be recorded: rerun logging is disabled (RERUN=off in the environment)")


class RunRecorder(EpisodeObserver):
    """Writes one run to an ``.rrd`` file: scene, poses, measures, immune state, events, messages.

    Args:
        path: the ``.rrd`` file to write (replaced if it exists).
        physics: the creature (its ``n_units`` names the units and lays out the views).
        controller: its name; one whose factory's ``telemetry`` names ``IMMUNE_STATE`` (SelfEx)
            gets the immune views.
        seed: the run's seed, shown with the physics.
        options: the controller's options, shown with the physics (JSON-ready values; others by name).
        settings: what to log and how often to send.
        recording_id: the recording's id; a fresh UUID when None.

    Raises:
        OSError: ``path`` cannot be written, or rerun logging is disabled (``RERUN=off``).
    """

    def __init__(
        self, path: str | Path, physics: CreatureConfig, *, controller: str, seed: int,
        options: Mapping[str, Any] | None = None, settings: TelemetryConfig | None = None,
        recording_id: str | None = None,
    ) -> None:
        self.path = ensure_writable(path, "rrd")
        self.physics = physics
        self.settings = settings or TelemetryConfig()
        self.controller, self.seed, self.options = controller, seed, dict(options or {})
        self.immune = resolve_controller(controller).shows(IMMUNE_STATE)  # what the controller says it reports
        self.agents = tuple(unit_name(i) for i in range(physics.n_units))
        self.recording_id = recording_id or str(uuid.uuid4())
        check_rerun_enabled()
        stream = rr.RecordingStream(entities.APPLICATION_ID, recording_id=self.recording_id)
        try:
            stream.save(self.path)
        except RuntimeError as exc:  # rerun reports a file it cannot create this way
            raise OSError(f"rrd path {str(self.path)!r} cannot be written: {exc}") from None
        # active, not only default: the viewer would otherwise keep a layout it saved for an earlier recording
        stream.send_blueprint(recording_blueprint(physics, self.immune), make_active=True, make_default=True)
        self._recording = stream
        self._closed = False
        stream.send_recording_name(f"{controller} seed {seed}")
        # what made it, as recording properties (each value a text; nested ones as JSON)
        stream.send_property(entities.PROVENANCE, rr.AnyValues(**{
            key: json.dumps(value) if isinstance(value, (dict, list)) or value is None else str(value)
            for key, value in provenance(physics, self.options).items()}))
        self._log_config(physics)
        self._index = {agent: i for i, agent in enumerate(self.agents)}
        self._time, self._phase, self._interval = 0.0, 0, 0
        self._poses = _Rows("position", "quaternion", "centre")
        self._pending_pose: tuple[float, int, int, tuple[NDArray[np.float64], ...]] | None = None
        self._hooked_env: CreatureEnv | None = None
        self._steps = _Rows("energy", "contacts")
        self._perturbation_rows = _Rows("origins", "vectors")
        self._intervals = _Rows("energy_total", "avg_delta_s", "unit_delta_s")
        self._immune = {agent: _Rows("concentration", "selected", "feedback") for agent in self.agents}
        self._heat_map = _Rows("concentrations")
        self._texts: dict[str, _Rows] = {}
        self._interval_ends: dict[int, tuple[float, int, NDArray[np.float64]]] = {}
        self._centre_path: list[NDArray[np.float64]] = []
        self._touching: frozenset[tuple[int, int]] = frozenset()
        self._last_position = np.zeros((physics.n_units, 3))
        self._summary: str | None = None
        self._problem: str | None = None
        self._log_series_styles()

    # -- context manager -------------------------------------------------------------

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None,
    ) -> None:
        self.close(error)

    def close(self, error: BaseException | None = None) -> None:
        """Logs how the run ended, sends what is buffered and the trajectory, and closes the file.

        Calling it again does nothing.

        Args:
            error: the exception ending the run, if one is (the context manager passes
                it), so that the recording says the run was aborted and why.
        """
        if self._closed:
            return
        self._closed = True
        try:
            if error is not None:
                reason = describe(error) if isinstance(error, KeyboardInterrupt) else f"{type(error).__name__}: {error}"
                so_far = f"; {self._summary}" if self._summary else ""
                self._text(entities.RUN_EVENTS, f"run aborted: {reason}{so_far}", "ERROR")
            elif self._problem:
                self._text(entities.RUN_EVENTS, f"run stopped early: {self._problem}; {self._summary}", "ERROR")
            elif self._summary:
                self._text(entities.RUN_EVENTS, f"run ended: {self._summary}", "INFO")
            self._flush()
            if len(self._centre_path) >= 2:
                self._recording.log(entities.TRAJECTORY, rr.LineStrips3D(
                    [np.asarray(self._centre_path)], radii=0.04 * self.physics.cube_edge, colors=[CENTRE_COLOUR],
                ), static=True)
        finally:
            self._recording.disconnect()  # writes the last rows and the footer

    # -- runner hooks ------------------------------------------------------------------

    def on_reset(self, env: CreatureEnv) -> None:
        """Logs the static scene and the pose at reset."""
        if tuple(env.possible_agents) != self.agents:
            raise ValueError(f"the env's agents {env.possible_agents} are not the recorder's {list(self.agents)}")
        if env.config != self.physics:
            self._log_config(env.config)
        log_scene(self._recording, env.engine.scene(), self.agents)
        every = substep_every(env.config, self.settings)
        if every is not None:
            env.set_substep_hook(self._on_substep, every)
            self._hooked_env = env
        self._perturbations_on = env.config.perturbation_probability > 0.0
        self._wall_contacts = env.engine.wall_contacts
        self._time, self._phase, self._interval = env.sim_time, 0, 0
        pose = env.unit_poses()
        self._poses.add(self._time, 0, 0, position=pose[0], quaternion=pose[1], centre=pose[2])
        self._centre_path.append(pose[2])
        self._last_position = pose[0]

    def on_step(self, env: CreatureEnv, infos: dict[str, dict[str, Any]]) -> None:
        """Buffers the step's pose, per-unit energy, wall contacts and perturbations."""
        start_time, start_phase = self._time, self._phase
        self._time, self._phase = env.sim_time, env.steps  # the env's step counter, not one of ours
        first = next(iter(infos.values()))
        self._interval = interval = int(first["interval"])
        if "physics_error" in first:  # the state is not to be trusted: log why and nothing else
            self._text(entities.RUN_EVENTS, first["physics_error"], "ERROR")
            return
        pose = env.unit_poses()
        self._centre_path.append(pose[2])
        if self._phase % self.settings.pose_every == 0:
            self._poses.add(self._time, self._phase, interval, position=pose[0], quaternion=pose[1], centre=pose[2])
            self._pending_pose = None
        else:
            self._pending_pose = (self._time, self._phase, interval, pose)
        count, touching = self._wall_contacts()
        self._steps.add(self._time, self._phase, interval,
                        energy=[infos[a]["energy"] for a in self.agents], contacts=count)
        for unit, wall in sorted(touching - self._touching):
            self._text(entities.WALL_CONTACT_EVENTS, f"{self.agents[unit]} touches {WALLS[wall]}", "INFO")
        self._touching = touching
        if self._perturbations_on:  # shown during the phase it hit, from the cube's place at its start
            origins, vectors = [], []
            for i, agent in enumerate(self.agents):
                impulse = infos[agent].get("perturbation")
                if impulse is not None:
                    origins.append(self._last_position[i])
                    vectors.append(np.asarray(impulse, dtype=np.float64))
                    self._text(entities.PERTURBATIONS, f"perturbation on {agent}: angular impulse "
                               f"{_vector(impulse)} N·m·s", "WARN", start_time, start_phase)
            self._perturbation_rows.add(start_time, start_phase, interval, origins=origins, vectors=vectors)
        self._last_position = pose[0]
        if "delta_s" in first:
            self._interval_ends[interval] = (self._time, self._phase, pose[0])
        if len(self._steps) >= self.settings.flush_every:
            self._flush()

    def on_interval(self, interval: int, reports: dict[str, IntervalReport], metrics: EpisodeMetrics) -> None:
        """Buffers the interval's measures, each unit's immune state and its mutations."""
        at = (self._time, self._phase, interval)
        unit_energy, unit_delta_s = metrics.unit_energy[-1], metrics.unit_delta_s[-1]
        self._intervals.add(*at, energy_total=float(sum(unit_energy)),  # as EpisodeMetrics.energy
                            avg_delta_s=float(np.mean(unit_delta_s)), unit_delta_s=list(unit_delta_s))
        concentrations: list[Sequence[float]] = []
        for agent in self.agents:
            report = reports.get(agent)
            concentrations.append(report.concentrations if report is not None else ())
            if report is None:
                continue
            if report.concentrations and report.selected is not None:
                self._immune[agent].add(*at, concentration=report.concentrations, selected=report.selected,
                                        feedback=report.feedback)
            if report.alpha and report.new_ids:
                action = report.new_actions[0] if report.new_actions else ((), ())
                self._text(entities.MUTATIONS, f"{agent} α mutation in interval {interval}: tied antibodies "
                           f"{list(report.alpha_parents)} -> antibody {report.new_ids[0]}, "
                           f"P {_vector(action[0])} N {_vector(action[1])}", "INFO")
            if report.beta and len(report.new_ids) > 1:
                action = report.new_actions[1] if len(report.new_actions) > 1 else ((), ())
                self._text(entities.MUTATIONS, f"{agent} β mutation in interval {interval}: antibody "
                           f"{report.beta_parent} mutated -> antibody {report.new_ids[1]}, "
                           f"P {_vector(action[0])} N {_vector(action[1])}; network reset", "WARN")
        if any(concentrations):
            self._heat_map.add(*at, concentrations=heat_map(concentrations))

    def on_fault(self, event: dict[str, Any]) -> None:
        """Logs a fault (a killed or lost agent process, a neighbour link given up; tcp transport)."""
        details = ", ".join(f"{key} {value}" for key, value in event.items())
        self._text(entities.FAULTS, f"fault: {details}", "ERROR")

    def _on_substep(self, time: float) -> None:
        """Buffers a pose from inside a phase (the env's substep hook)."""
        position, quaternion, centre = self._hooked_env.unit_poses(refresh=True)
        self._poses.add(time, self._phase, self._phase // 2,
                        position=position, quaternion=quaternion, centre=centre)
        self._centre_path.append(centre)

    def on_end(self, result: EpisodeResult) -> None:
        """Logs the last pose if it was skipped, and the messages; sends everything.

        ``close`` logs how the run ended: it also knows of an exception that ends it.
        """
        if self._hooked_env is not None:
            self._hooked_env.set_substep_hook(None)
            self._hooked_env = None
        if self._pending_pose is not None:
            time, phase, interval, pose = self._pending_pose
            self._poses.add(time, phase, interval, position=pose[0], quaternion=pose[1], centre=pose[2])
            self._pending_pose = None
        if self.settings.messages and result.traffic:
            self._log_messages(result.traffic)
        summary = result.metrics.summary()
        self._summary = (f"{result.controller} seed {result.seed}: {result.metrics.intervals} intervals, "
                         f"mean EnC_tot {summary['energy']:.3f}, mean avgΔS {summary['avg_delta_s']:.4f}, "
                         f"mutations α {result.mutations['alpha']} β {result.mutations['beta']}, "
                         f"{len(result.traffic)} messages")
        self._problem = result.failure or result.metrics.physics_error
        self._flush()

    # -- helpers -----------------------------------------------------------------------

    def _text(self, entity: str, text: str, level: str, time: float | None = None, phase: int | None = None) -> None:
        rows = self._texts.setdefault(entity, _Rows("text", "level"))
        rows.add(self._time if time is None else time, self._phase if phase is None else phase, self._interval,
                 text=text, level=level)

    def _log_messages(self, traffic: Sequence[Message]) -> None:
        """Buffers one row of arrows per interval, at the interval's end."""
        by_interval: dict[int, list[Message]] = defaultdict(list)
        for message in traffic:
            by_interval[message.interval].append(message)
        rows = _Rows("origins", "vectors", "colours")
        records: list[str] = []
        for interval in sorted(by_interval):
            time, phase, positions = self._interval_ends.get(interval, (self._time, self._phase, self._last_position))
            origins, vectors, colours = message_arrows(by_interval[interval], positions, self._index,
                                                       self.physics.cube_edge)
            rows.add(time, phase, interval, origins=origins, vectors=vectors, colours=colours)
            records += [json.dumps(message.to_dict()) for message in by_interval[interval]]
        lengths = [len(o) for o in rows.fields["origins"]]
        self._recording.send_columns(entities.MESSAGES, indexes=rows.indexes(), columns=[
            *rr.Arrows3D.columns(origins=np.concatenate(rows.fields["origins"]),
                                 vectors=np.concatenate(rows.fields["vectors"]),
                                 colors=np.concatenate(rows.fields["colours"])).partition(lengths),
            *rr.AnyValues.columns(**{entities.MESSAGE_RECORD: records}).partition(lengths),
        ])

    def _log_config(self, physics: CreatureConfig) -> None:
        parts = [f"# {self.controller}, seed {self.seed}", "", "## CreatureConfig", "",
                 "```json", json.dumps(asdict(physics), indent=2), "```"]
        if self.options:
            parts += ["", "## Controller options", "", "```json", json.dumps(self.options, indent=2, default=lambda v: f"<{type(v).__name__}>"), "```"]
        parts += ["", "## TelemetryConfig", "", "```json", json.dumps(asdict(self.settings), indent=2), "```"]
        self._recording.log(entities.CONFIG, rr.TextDocument("\n".join(parts), media_type=rr.MediaType.MARKDOWN),
                            static=True)

    def _log_series_styles(self) -> None:
        """Series names, logged once as static data (never per row)."""
        log = self._recording.log
        log(entities.ENERGY_TOTAL, rr.SeriesLines(names="EnC_tot"), static=True)
        log(entities.AVG_DELTA_S, rr.SeriesLines(names="avgΔS"), static=True)
        log(entities.UNIT_ENERGY, rr.SeriesLines(names=list(self.agents)), static=True)
        log(entities.UNIT_DELTA_S, rr.SeriesLines(names=list(self.agents)), static=True)
        log(entities.WALL_CONTACTS, rr.SeriesLines(names="cube-wall contacts"), static=True)
        # the centre of mass is a frame that only translates (the camera follows it): its dot sits at its origin
        log(entities.CENTRE_OF_MASS, rr.Points3D([[0.0, 0.0, 0.0]], radii=0.15 * self.physics.cube_edge,
                                                 colors=[CENTRE_COLOUR]), static=True)
        if self.immune:
            for agent in self.agents:
                log(entities.selected(agent), rr.SeriesPoints(names="selected antibody", markers="circle",
                                                              marker_sizes=3.0), static=True)
                log(entities.feedback(agent), rr.SeriesPoints(names="feedback sign", markers="circle"), static=True)
                log(entities.concentration(agent), [ColorBatch(BAR_COLOUR).described(rr.BarChart.descriptor_color())],
                    static=True)
            # concentrations lie in (0, 1): one fixed colour range for every interval, shown by the scale
            log(entities.IMMUNE_HEAT_MAP, rr.Tensor.from_fields(value_range=CONCENTRATION_RANGE), static=True)
            log(entities.IMMUNE_COLOUR_SCALE, rr.Tensor(
                np.linspace(*CONCENTRATION_RANGE, 101, dtype=np.float32), dim_names=("concentration",),
                value_range=CONCENTRATION_RANGE), static=True)

    def _flush(self) -> None:
        """Sends every buffered row with ``send_columns``, one call per entity."""
        send = self._recording.send_columns
        if self._poses:
            rows = self._poses
            indexes = rows.indexes()
            position = np.asarray(rows.fields["position"])
            quaternion = wxyz_to_xyzw(np.asarray(rows.fields["quaternion"]))
            for i, agent in enumerate(self.agents):
                send(entities.unit(agent), indexes=indexes,
                     columns=rr.Transform3D.columns(translation=position[:, i], quaternion=quaternion[:, i]))
            send(entities.CENTRE_OF_MASS, indexes=indexes,
                 columns=rr.Transform3D.columns(translation=np.asarray(rows.fields["centre"])))
            rows.clear()
        if self._steps:
            rows = self._steps
            indexes = rows.indexes()
            energy = np.asarray(rows.fields["energy"], dtype=np.float64)
            send(entities.UNIT_ENERGY, indexes=indexes, columns=rr.Scalars.columns(
                scalars=energy.ravel()).partition(np.full(len(rows), energy.shape[1])))
            send(entities.WALL_CONTACTS, indexes=indexes,
                 columns=rr.Scalars.columns(scalars=np.asarray(rows.fields["contacts"], dtype=np.float64)))
            rows.clear()
        if self._perturbation_rows:
            rows = self._perturbation_rows
            origins, vectors = rows.fields["origins"], rows.fields["vectors"]
            flat_origins = [o for row in origins for o in row]
            send(entities.PERTURBATION_ARROWS, indexes=rows.indexes(), columns=rr.Arrows3D.columns(
                origins=np.asarray(flat_origins).reshape(-1, 3),
                vectors=np.asarray([v for row in vectors for v in row]).reshape(-1, 3),
                colors=np.tile(np.array([230, 120, 20], dtype=np.uint8), (len(flat_origins), 1)),
            ).partition([len(row) for row in origins]))
            rows.clear()
        if self._intervals:
            rows = self._intervals
            indexes = rows.indexes()
            send(entities.ENERGY_TOTAL, indexes=indexes,
                 columns=rr.Scalars.columns(scalars=np.asarray(rows.fields["energy_total"])))
            send(entities.AVG_DELTA_S, indexes=indexes,
                 columns=rr.Scalars.columns(scalars=np.asarray(rows.fields["avg_delta_s"])))
            unit_delta_s = np.asarray(rows.fields["unit_delta_s"], dtype=np.float64)
            send(entities.UNIT_DELTA_S, indexes=indexes, columns=rr.Scalars.columns(
                scalars=unit_delta_s.ravel()).partition(np.full(len(rows), unit_delta_s.shape[1])))
            rows.clear()
        for agent, rows in self._immune.items():
            if rows:
                self._flush_immune(agent, rows)
        if self._heat_map:
            self._log_tensors(entities.IMMUNE_HEAT_MAP, self._heat_map, "concentrations",
                              rr.Tensor.descriptor_data(), dim_names=("unit", "antibody"))
            self._heat_map.clear()
        for entity, rows in self._texts.items():
            if rows:
                send(entity, indexes=rows.indexes(),
                     columns=rr.TextLog.columns(text=rows.fields["text"], level=rows.fields["level"]))
                rows.clear()

    def _log_tensors(self, entity: str, rows: _Rows, field: str, descriptor: rr.ComponentDescriptor,
                     dim_names: Sequence[str] | None = None, dtype: type = np.float32) -> None:
        """Logs one tensor per row: tensors of a growing length cannot share a column.

        The component batch is built directly: an archetype (``rr.BarChart``, ``rr.Tensor``)
        costs two to three times as much CPU per row.
        """
        stream = self._recording
        for time, phase, interval, value in zip(rows.time, rows.phase, rows.interval, rows.fields[field]):
            stream.set_time(entities.SIM_TIME, duration=time)
            stream.set_time(entities.PHASE, sequence=phase)
            stream.set_time(entities.INTERVAL, sequence=interval)
            stream.log(entity, [TensorDataBatch(TensorData(array=np.asarray(value, dtype=dtype),
                                                                  dim_names=dim_names)).described(descriptor)])
        stream.reset_time()

    def _flush_immune(self, agent: str, rows: _Rows) -> None:
        send = self._recording.send_columns
        indexes = rows.indexes()
        self._log_tensors(entities.concentration(agent), rows, "concentration", rr.BarChart.descriptor_values(),
                          dtype=np.float64)  # the exact values, for reading back (the heat map is for the eye)
        feedback = rows.fields["feedback"]
        colours = np.array([_FEEDBACK_COLOURS.get(int(np.sign(f)), _FEEDBACK_COLOURS[0]) for f in feedback],
                           dtype=np.uint8)
        send(entities.selected(agent), indexes=indexes, columns=[
            *rr.Scalars.columns(scalars=np.asarray(rows.fields["selected"], dtype=np.float64)),
            *rr.SeriesPoints.columns(colors=colours),
        ])
        send(entities.feedback(agent), indexes=indexes,
             columns=rr.Scalars.columns(scalars=np.asarray(feedback, dtype=np.float64)))
        rows.clear()
