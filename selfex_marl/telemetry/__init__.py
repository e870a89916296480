"""Telemetry: a run recorded as a rerun ``.rrd`` file (the only package that imports rerun).

``selfex run --rrd PATH`` writes one; ``rerun PATH`` opens it; :func:`open_recording`
reads it back as numpy arrays. ``docs/telemetry.md`` lists the entities and timelines.
"""

from selfex_marl.telemetry.reader import NotARecordingError, Recording, open_recording
from selfex_marl.telemetry.recorder import RunRecorder, TelemetryConfig

__all__ = ["NotARecordingError", "Recording", "RunRecorder", "TelemetryConfig", "open_recording"]
