"""The repertoire file: every unit written once, read back all together or one unit alone."""

from __future__ import annotations

import numpy as np
import pytest

from selfex_marl.agents import Repertoire, repertoire_store

FIRST = Repertoire(
    conditions=[[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
    actions=[[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[0.0, 0.5, -0.5], [0.0, 0.0, -1.0]]],
    expected_distance=[0.2, 0.3], energy=[1.0, 2.0], origin=[0, 4],
)
SECOND = FIRST.append([0.0, 1.0, 0.0, 0.0], [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]], 0.125, 2.0, -1)


def same(a: Repertoire, b: Repertoire) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) and getattr(a, f).dtype == getattr(b, f).dtype
               for f in repertoire_store.FIELDS)


def test_the_file_holds_every_field_of_every_unit(tmp_path):
    path = tmp_path / "r.npz"
    path.write_bytes(repertoire_store.encode([FIRST, SECOND]))
    with np.load(path) as data:
        assert sorted(data.files) == sorted(f"{u}_{f}" for u in (0, 1) for f in repertoire_store.FIELDS)
        np.testing.assert_array_equal(data["1_expected_distance"], [0.2, 0.3, 0.125])
    assert repertoire_store.FIELDS == ("conditions", "actions", "expected_distance", "energy", "origin")


def test_all_units_and_one_unit_read_back_exactly(tmp_path):
    path = tmp_path / "r.npz"
    path.write_bytes(repertoire_store.encode([FIRST, SECOND]))
    first, second = repertoire_store.load_all(path, 2)
    assert same(first, FIRST) and same(second, SECOND)
    assert same(repertoire_store.load_unit(path, 1), SECOND)


def test_a_unit_the_file_does_not_hold_is_a_key_error(tmp_path):
    path = tmp_path / "r.npz"
    path.write_bytes(repertoire_store.encode([FIRST]))
    with pytest.raises(KeyError):
        repertoire_store.load_unit(path, 1)
    with pytest.raises(KeyError):
        repertoire_store.load_all(path, 2)
