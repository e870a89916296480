"""The one file format of repertoires: one ``.npz`` holding every unit's antibodies.

The pre-experiment writes it (its cache), and both the in-process runs and each agent
process of a tcp run read it back: :func:`load_all` for every unit, :func:`load_unit` for
one. Array ``"{unit}_{field}"`` holds field ``field`` of unit ``unit``'s
:class:`~selfex_marl.agents.antibody.Repertoire`. :func:`encode` returns the file's
bytes; the caller writes them (atomically: :func:`selfex_marl.runtime.io.write_bytes`).
"""

from __future__ import annotations

import dataclasses
import io
import os
from collections.abc import Sequence

import numpy as np

from selfex_marl.agents.antibody import Repertoire

FIELDS = tuple(f.name for f in dataclasses.fields(Repertoire))
"""The arrays of one repertoire, in the file under ``"{unit}_{field}"``."""


def encode(repertoires: Sequence[Repertoire]) -> bytes:
    """Returns the ``.npz`` bytes holding ``repertoires`` (unit 0 first)."""
    buffer = io.BytesIO()
    np.savez(buffer, **{f"{unit}_{name}": getattr(r, name) for unit, r in enumerate(repertoires) for name in FIELDS})
    return buffer.getvalue()


def load_unit(path: str | os.PathLike, unit: int) -> Repertoire:
    """Reads unit ``unit``'s repertoire.

    Raises:
        OSError: the file cannot be read.
        KeyError: the file has no repertoire for ``unit``.
    """
    with np.load(path) as data:
        return Repertoire(**{name: data[f"{unit}_{name}"] for name in FIELDS})


def load_all(path: str | os.PathLike, n_units: int) -> tuple[Repertoire, ...]:
    """Reads the repertoires of units ``0 .. n_units - 1``.

    Raises:
        OSError: the file cannot be read.
        KeyError: the file holds fewer units.
    """
    with np.load(path) as data:
        return tuple(Repertoire(**{name: data[f"{unit}_{name}"] for name in FIELDS}) for unit in range(n_units))
