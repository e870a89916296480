"""Argument types shared by the sub-commands."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Mapping
from pathlib import Path

from selfex_marl.runtime.io import writes_in_place


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse ``type``: an int >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an int >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    return parse


positive_int = int_at_least(1)
"""``--intervals``, ``--runs``, ``--workers``, ``--trials`` ..."""
non_negative_int = int_at_least(0)
"""``--seed``."""


def path_argument(text: str) -> Path:
    """An argparse ``type``: a non-empty path (``--json ""`` would otherwise mean "no output")."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"must be a path, got {text!r}")
    return Path(text)


def check_distinct_outputs(outputs: Mapping[str, str | os.PathLike | None]) -> None:
    """Refuses two options that would write one file (``--json X --rrd X``: one output lost).

    ``outputs`` maps option names to paths (None: not given). Paths are compared after
    resolving symlinks, and hard links by inode; devices and ``/dev/stdout`` may repeat.

    Raises:
        ValueError: naming both options and the path.
    """
    seen: dict[tuple, str] = {}
    for option, path in outputs.items():
        if path is None or writes_in_place(path):
            continue
        real = os.path.realpath(path)
        try:
            status = os.stat(real)
            identity: tuple = (status.st_dev, status.st_ino)
        except OSError:  # not there (yet): the path is its identity
            identity = (real,)
        if identity in seen:
            raise ValueError(f"{seen[identity]} and {option} name the same file {str(path)!r}: one would be lost")
        seen[identity] = option
