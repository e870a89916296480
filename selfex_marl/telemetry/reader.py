"""Reads a recording back as numpy arrays, one row per interval, without a viewer.

It reads the file's chunks with ``rerun.chunk.RrdReader`` (no other dependency) and decodes
rerun's nested tensor structs itself::

    recording = open_recording("out/demo/selfex.rrd")
    recording.concentrations("unit_3")  # intervals × antibodies; NaN where an antibody did not exist yet

``docs/telemetry.md`` shows a worked example.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray
from rerun.chunk import RrdReader

from selfex_marl.telemetry import entities


class NotARecordingError(ValueError):
    """The file is missing, unreadable, or not a recording the recorder wrote."""


@dataclass(frozen=True)
class _Column:
    """One component of one entity over time: the ``interval`` of each row and its value."""

    interval: NDArray[np.int64]
    values: list[Any]


def _read(path: Path) -> tuple[Any, dict[str, dict[str, _Column]], dict[str, dict[str, Any]]]:
    """The file's recording, its temporal columns (entity -> component -> rows) and its static values."""
    try:
        reader = RrdReader(path)
        recordings = reader.recordings()
        chunks = list(reader.stream())
    except (RuntimeError, ValueError) as exc:
        raise NotARecordingError(f"{str(path)!r} is not a readable rerun recording: {exc}") from None
    if len(recordings) != 1 or recordings[0].application_id != entities.APPLICATION_ID:
        found = [r.application_id for r in recordings]
        raise NotARecordingError(f"{str(path)!r} holds no single {entities.APPLICATION_ID} recording "
                                 f"(application ids found: {found})")
    rows: dict[str, dict[str, list[tuple[int, int, Any]]]] = defaultdict(lambda: defaultdict(list))
    static: dict[str, dict[str, Any]] = defaultdict(dict)
    for chunk in chunks:
        entity = chunk.entity_path
        if entity.startswith(entities.WORLD + "/") and entity != entities.MESSAGES:
            continue  # the scene and the poses: the bulk of the file, and not read here
        batch = chunk.to_record_batch()
        components = [name for name in batch.schema.names if name not in ("rerun.controls.RowId", "log_time")
                      and name not in (entities.SIM_TIME, entities.PHASE, entities.INTERVAL)]
        if chunk.is_static:
            for name in components:  # the last row logged is the one that counts
                static[entity][name] = batch.column(name).to_pylist()[-1]
            continue
        interval = batch.column(entities.INTERVAL).to_pylist()
        time = batch.column(entities.SIM_TIME).cast(pa.int64()).to_pylist()
        for name in components:
            rows[entity][name] += zip(time, interval, batch.column(name).to_pylist())
    columns = {}
    for entity, by_name in rows.items():
        columns[entity] = {}
        for name, values in by_name.items():
            values.sort(key=lambda row: row[:2])  # chunks may come in any order
            columns[entity][name] = _Column(np.array([row[1] for row in values], dtype=np.int64),
                                            [row[2] for row in values])
    return recordings[0], columns, dict(static)


def _decoded(text: str) -> Any:
    """A provenance value: JSON where it was written as JSON (nested values, null), else the text."""
    try:
        return json.loads(text) if text[:1] in "{[" or text == "null" else text
    except ValueError:
        return text


def _tensor(value: dict[str, Any]) -> NDArray[np.float64]:
    """A rerun ``TensorData`` struct (shape, names, buffer) as a numpy array."""
    return np.asarray(value["buffer"], dtype=np.float64).reshape(value["shape"])


class Recording:
    """A recorded run as arrays; the per-interval ones have one row per interval of :attr:`intervals`.

    Attributes:
        path: the file.
        recording_id: the recording's id (``RunRecorder.recording_id``).
        name: ``"<controller> seed <seed>"``.
        units: the unit ids, in chain order.
        intervals: the intervals the run completed (0, 1, ...), one per row.
        energy_total: EnC_tot per interval (= ``EpisodeMetrics.energy``).
        avg_delta_s: avgΔS per interval (= ``EpisodeMetrics.avg_delta_s``).
        delta_s: each unit's ΔS, intervals × units (= ``EpisodeMetrics.unit_delta_s``).
        energy: each unit's energy P + N, intervals × units (= ``EpisodeMetrics.unit_energy``),
            the sum of the interval's two per-phase values (NaN where no step was recorded).
        messages: every message, in the order sent within each interval, as the dict its
            ``to_dict()`` gives (``type``, ``sender``, ``receiver``, ``interval``, ``round``, ...).
        provenance: what made the file (versions, git state, machine, command), empty if it
            does not say.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        recording, self._columns, static = _read(self.path)
        self.recording_id: str = recording.recording_id
        self.name: str | None = static.get("/__properties", {}).get("RecordingInfo:name", [None])[0]
        self.provenance: dict[str, Any] = {
            key.rsplit(":", 1)[-1]: _decoded(values[0])
            for key, values in static.get(f"/__properties/{entities.PROVENANCE}", {}).items() if values}
        # the per-unit series are named after the units, in chain order
        self.units: tuple[str, ...] = tuple(static.get(entities.UNIT_DELTA_S, {}).get("SeriesLines:names", ()))
        avg = self._column(entities.AVG_DELTA_S, "Scalars:scalars")
        self.intervals: NDArray[np.int64] = avg.interval
        self._rows = {int(interval): row for row, interval in enumerate(avg.interval)}
        self.avg_delta_s = np.array([row[0] for row in avg.values], dtype=np.float64)
        self.energy_total = self._per_interval(entities.ENERGY_TOTAL, "Scalars:scalars")[:, 0]
        self.delta_s = self._per_interval(entities.UNIT_DELTA_S, "Scalars:scalars")
        steps = self._columns.get(entities.UNIT_ENERGY, {}).get("Scalars:scalars", _Column(np.zeros(0, np.int64), []))
        self.energy = np.zeros((len(self.intervals), len(self.units)))
        phases = np.zeros(len(self.intervals), dtype=np.int64)
        for row, value in self._each_row(steps.interval, steps.values):
            self.energy[row] += value
            phases[row] += 1
        self.energy[phases == 0] = np.nan  # no step of the interval recorded
        messages = self._columns.get(entities.MESSAGES, {}).get(entities.MESSAGE_RECORD)
        self.messages: list[dict[str, Any]] = [json.loads(text) for row in (messages.values if messages else [])
                                               for text in row]

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}, {self.name!r}, {len(self.units)} units, {len(self.intervals)} intervals)"

    def concentrations(self, unit: str) -> NDArray[np.float64]:
        """``unit``'s concentration of every antibody after each interval's update: intervals × antibodies.

        Column j is the unit's antibody id j; an antibody added by a mutation is a new column,
        NaN in the intervals before it existed (and in an interval the unit did not report).

        Raises:
            KeyError: ``unit`` is not in the recording, or the run has no immune state (a pattern run).
        """
        column = self._immune(unit, entities.concentration(unit), "BarChart:values")
        rows = [_tensor(value[0]) for value in column.values]
        matrix = np.full((len(self.intervals), max((len(r) for r in rows), default=0)), np.nan)
        for row, values in self._each_row(column.interval, rows):
            matrix[row, :len(values)] = values
        return matrix

    def selected(self, unit: str) -> NDArray[np.int64]:
        """The antibody ``unit`` selected for the next interval, per interval (-1 where it did not report)."""
        return self._immune_scalars(unit, entities.selected(unit))

    def feedback(self, unit: str) -> NDArray[np.int64]:
        """The feedback sign (+1/-1) of the antibody ``unit`` tested, per interval (0 where it did not report)."""
        return self._immune_scalars(unit, entities.feedback(unit), missing=0)

    # -- helpers -----------------------------------------------------------------------

    def _column(self, entity: str, component: str) -> _Column:
        try:
            return self._columns[entity][component]
        except KeyError:
            raise NotARecordingError(f"{str(self.path)!r} has no {entity} ({component}): "
                                     "not a run recorded by RunRecorder, or one that ended before its first interval"
                                     ) from None

    def _per_interval(self, entity: str, component: str) -> NDArray[np.float64]:
        column = self._column(entity, component)
        matrix = np.full((len(self.intervals), len(column.values[0])), np.nan)
        for row, value in self._each_row(column.interval, column.values):
            matrix[row] = value
        return matrix

    def _each_row(self, intervals: NDArray[np.int64], values: list[Any]) -> list[tuple[int, Any]]:
        """``(row, value)`` for each value of an interval the run completed."""
        return [(self._rows[int(i)], value) for i, value in zip(intervals, values) if int(i) in self._rows]

    def _immune(self, unit: str, entity: str, component: str) -> _Column:
        if unit not in self.units:
            raise KeyError(f"{unit!r} is not a unit of {str(self.path)!r}; its units are {', '.join(self.units)}")
        column = self._columns.get(entity, {}).get(component)
        if column is None:
            raise KeyError(f"{str(self.path)!r} ({self.name}) has no immune state for {unit}: only SelfEx runs do")
        return column

    def _immune_scalars(self, unit: str, entity: str, missing: int = -1) -> NDArray[np.int64]:
        column = self._immune(unit, entity, "Scalars:scalars")
        values = np.full(len(self.intervals), missing, dtype=np.int64)
        for row, value in self._each_row(column.interval, column.values):
            values[row] = int(value[0])
        return values


def open_recording(path: str | Path) -> Recording:
    """Reads a recording written by :class:`~selfex_marl.telemetry.RunRecorder` (``selfex run --rrd``, ``selfex demo``).

    Raises:
        NotARecordingError: ``path`` is missing, not an ``.rrd`` file, or not a run's recording.
    """
    return Recording(path)
