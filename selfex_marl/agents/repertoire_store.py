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
from collections.abc import Mapping, Sequence

import numpy as np

from selfex_marl.agents.antibody import Repertoire

FIELDS = tuple(f.name for f in dataclasses.fields(Repertoire))
"""The arrays of one repertoire, in the file under ``"{unit}_{field}"``."""
MEANS_PREFIX = "mean_"


def encode(repertoires: Sequence[Repertoire], pattern_means: Mapping[str, np.ndarray] | None = None) -> bytes:
    """Returns the ``.npz`` bytes holding ``repertoires`` (unit 0 first).

    Args:
        pattern_means: kind -> (n_units, n_patterns) mean ΔS of each unit under each
            pattern (``"perturbed"``, ``"unperturbed"``), stored as ``"mean_{kind}"``
            for ``SelfExConfig.expected_seeding``.
    """
    buffer = io.BytesIO()
    arrays = {f"{unit}_{name}": getattr(r, name) for unit, r in enumerate(repertoires) for name in FIELDS}
    arrays.update({f"{MEANS_PREFIX}{kind}": np.asarray(values) for kind, values in (pattern_means or {}).items()})
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def load_pattern_means(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Reads the ``pattern_means`` that :func:`encode` stored (empty if none)."""
    with np.load(path) as data:
        return {name[len(MEANS_PREFIX):]: data[name] for name in data.files if name.startswith(MEANS_PREFIX)}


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
