"""Telemetry: a run recorded as a rerun ``.rrd`` file (the only package that imports rerun).

``selfex run --rrd PATH`` writes one; ``rerun PATH`` opens it. ``docs/telemetry.md``
lists the entities and timelines.
"""

from selfex_marl.telemetry.recorder import RunRecorder, TelemetryConfig

__all__ = ["RunRecorder", "TelemetryConfig"]
