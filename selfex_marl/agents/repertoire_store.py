"""The one file format of repertoires: one ``.npz`` holding every unit's antibodies.

The pre-experiment writes it (its cache), and both the in-process runs and each agent
process of a tcp run read it back: :func:`load_all` for every unit, :func:`load_unit` for
one. Array ``"{unit}_{field}"`` holds field ``field`` of unit ``unit``'s
:class:`~selfex_marl.agents.antibody.Repertoire`. :func:`encode` returns the file's
bytes; the caller writes them (atomically: :func:`selfex_marl.runtime.io.write_bytes`).
A file may also hold a ``"key"`` (what the repertoires were made from), which
:func:`load_checked` compares, with every array, before trusting the file, and each
unit's mean ΔS per pattern, perturbed and not (``"mean_perturbed"``,
``"mean_unperturbed"``, for ``SelfExConfig.expected_seeding``; :func:`load_pattern_means`),
and what made it (``"provenance"``, the JSON text of :func:`selfex_marl.provenance.provenance`).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import zipfile
import zlib
from collections.abc import Mapping, Sequence

import numpy as np

from selfex_marl.agents.antibody import Repertoire

FIELDS = tuple(f.name for f in dataclasses.fields(Repertoire))
"""The arrays of one repertoire, in the file under ``"{unit}_{field}"``."""
MEAN_KINDS = ("perturbed", "unperturbed")
"""The per-pattern mean ΔS a pre-experiment cache holds, as ``"mean_{kind}"`` (n_units, n_patterns)."""


class CorruptStore(ValueError):
    """A file that cannot be read as a repertoire store, or holds other than what was asked for."""


def encode(repertoires: Sequence[Repertoire], key: str | None = None,
           pattern_means: Mapping[str, np.ndarray] | None = None, provenance: Mapping | None = None) -> bytes:
    """Returns the ``.npz`` bytes holding ``repertoires`` (unit 0 first), and ``key``,
    ``pattern_means`` (kind -> (n_units, n_patterns), kinds of :data:`MEAN_KINDS`) and
    ``provenance`` (JSON-ready) if given."""
    arrays = {f"{unit}_{name}": getattr(r, name) for unit, r in enumerate(repertoires) for name in FIELDS}
    if key is not None:
        arrays["key"] = np.array(key)
    if provenance is not None:
        arrays["provenance"] = np.array(json.dumps(provenance, sort_keys=True))
    arrays.update({f"mean_{kind}": np.asarray(values, dtype=np.float64) for kind, values in (pattern_means or {}).items()})
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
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


def load_checked(path: str | os.PathLike, n_units: int, key: str | None, n_antibodies: int) -> tuple[Repertoire, ...]:
    """:func:`load_all`, trusting the file only if it holds ``key`` (None: any key), exactly the
    arrays of ``n_units`` units (no pickled objects) and valid repertoires of ``n_antibodies`` each.

    Raises:
        CorruptStore: saying what is wrong (truncated, empty, not an ``.npz``, another key,
            missing or extra arrays, bad values); never numpy's advice to unpickle.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            if "key" not in data.files or (key is not None and str(data["key"]) != key):
                raise CorruptStore("no key, or another key than its name's")
            expected = {"key", *(f"{unit}_{name}" for unit in range(n_units) for name in FIELDS),
                        *(f"mean_{kind}" for kind in MEAN_KINDS)}
            if set(data.files) - {"provenance"} != expected:
                raise CorruptStore(f"arrays {sorted((set(data.files) - {'provenance'}) ^ expected)} missing or "
                                   f"unexpected (for {n_units} units)")
            repertoires = tuple(Repertoire(**{name: data[f"{unit}_{name}"] for name in FIELDS})
                                for unit in range(n_units))
    except CorruptStore:
        raise
    except (OSError, ValueError, TypeError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        raise CorruptStore(f"not a readable .npz file: {type(exc).__name__}") from None
    if any(len(r) != n_antibodies for r in repertoires):
        raise CorruptStore(f"repertoires of {sorted({len(r) for r in repertoires})} antibodies, not {n_antibodies}")
    return repertoires


def load_pattern_means(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The per-pattern mean ΔS :func:`encode` stored: kind -> (n_units, n_patterns); empty if none."""
    with np.load(path, allow_pickle=False) as data:
        return {kind: data[f"mean_{kind}"] for kind in MEAN_KINDS if f"mean_{kind}" in data.files}
