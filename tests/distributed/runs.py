"""Runs of the CLI that the tcp tests compare against: the in-process run's JSON."""

from __future__ import annotations

import json
from pathlib import Path

from selfex_marl.cli.main import main


def inprocess_json(folder: Path, n: int, cache: Path, intervals: int) -> dict:
    """``selfex run``'s JSON for ``n`` units, in-process, from the pre-experiment file ``cache``."""
    out = folder / "inprocess.json"
    assert main(["--physics", f"n_units={n}", "run", "--repertoires", str(cache), "--intervals", str(intervals),
                 "--json", str(out)]) == 0
    return json.loads(out.read_text())
