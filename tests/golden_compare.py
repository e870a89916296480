"""Compares a command's output with its golden file: what is discrete exactly, floats within a tolerance.

Floating point differs across CPUs (another CPU gives other last bits, and a chaotic run
amplifies them), so a golden file written on one machine is matched on another only
within :data:`RELATIVE`. What is discrete, message types, senders, receivers, their
order, selected antibody ids, mutation counts, must be equal. ``"provenance"`` (what
made the file: machine, versions, git state) is not compared.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

RELATIVE = 1e-6
"""The tolerance on floats at the golden runs' length (3 intervals): CPUs seen differ by 1e-14 to 1e-10."""
ABSOLUTE = 1e-12
"""Floor for values near zero."""


def first_difference(expected: Any, actual: Any, where: str = "") -> str | None:
    """The first place where ``actual`` differs from ``expected``, described, or None."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        keys = [k for k in expected if k != "provenance"]
        extra = sorted(set(actual) - set(expected) - {"provenance"})
        missing = [k for k in keys if k not in actual]
        if missing or extra:
            return f"{where or 'top level'}: keys missing {missing}, unexpected {extra}"
        for key in keys:
            found = first_difference(expected[key], actual[key], f"{where}.{key}")
            if found:
                return found
        return None
    if isinstance(expected, list) and isinstance(actual, list):
        if len(expected) != len(actual):
            return f"{where}: {len(actual)} items, golden has {len(expected)}"
        for index, (e, a) in enumerate(zip(expected, actual)):
            found = first_difference(e, a, f"{where}[{index}]")
            if found:
                return found
        return None
    if isinstance(expected, float) and isinstance(actual, (float, int)) and not isinstance(actual, bool):
        if math.isclose(expected, actual, rel_tol=RELATIVE, abs_tol=ABSOLUTE):
            return None
        relative = abs(actual - expected) / max(abs(expected), ABSOLUTE)
        return f"{where}: {actual!r}, golden {expected!r} (relative difference {relative:.2g} > {RELATIVE:g})"
    if type(expected) is not type(actual) or expected != actual:
        return f"{where}: {actual!r}, golden {expected!r} (must be equal)"
    return None


def read(path: Path) -> Any:
    """A JSON file, or a JSON-lines file as a list (one item per line)."""
    text = path.read_text()
    if path.suffix == ".jsonl":
        return [json.loads(line) for line in text.splitlines() if line]
    return json.loads(text)


def without_provenance(data: Any) -> Any:
    """``data`` without its top-level ``"provenance"`` entry (runs on one machine compare exactly)."""
    return {k: v for k, v in data.items() if k != "provenance"} if isinstance(data, dict) else data
