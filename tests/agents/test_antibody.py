"""Repertoire: validation, immutability, append."""

from __future__ import annotations

import numpy as np
import pytest

from selfex_marl.agents import ORIGIN_ALPHA, Repertoire


def two_antibodies(**overrides: object) -> Repertoire:
    fields = {
        "conditions": [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
        "actions": [[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[0.0, 0.5, -0.5], [0.0, 0.0, -1.0]]],
        "expected_distance": [0.2, 0.3],
        "energy": [1.0, 2.0],
        "origin": [0, 4],
    }
    return Repertoire(**{**fields, **overrides})


def test_fields_are_read_only_copies() -> None:
    conditions = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    rep = two_antibodies(conditions=conditions)
    conditions[0, 0] = 0.0  # the caller's array is not the repertoire's
    assert rep.conditions[0, 0] == 1.0
    with pytest.raises(ValueError):
        rep.energy[0] = 0.0
    assert len(rep) == 2 and rep.origin.dtype == np.int64


def test_append_returns_a_new_repertoire() -> None:
    rep = two_antibodies()
    grown = rep.append([0.0, 1.0, 0.0, 0.0], [[0.0, 0.5, 0.5], [0.0, 0.0, 0.0]], 0.25, 1.0, ORIGIN_ALPHA)
    assert len(rep) == 2 and len(grown) == 3
    np.testing.assert_array_equal(grown.actions[2], [[0.0, 0.5, 0.5], [0.0, 0.0, 0.0]])
    assert (grown.expected_distance[2], grown.energy[2], grown.origin[2]) == (0.25, 1.0, ORIGIN_ALPHA)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("conditions", [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.1, 0.0]]),  # not unit
        ("conditions", [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),  # not 4 wide
        ("actions", [[[0.6, 0.6, 0.0], [0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]),  # |P|_1 = 1.2
        ("actions", [[[0.0, 0.0, 0.0], [0.0, 0.7, -0.7]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]),  # |N|_1 = 1.4
        ("expected_distance", [0.2, float("nan")]),
        ("expected_distance", [0.2, -0.1]),
        ("energy", [0.2, 2.5]),
        ("origin", [0, 1, 2]),  # wrong length
        ("origin", [0, -3]),
    ],
)
def test_validation(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"Repertoire.{field}"):
        two_antibodies(**{field: value})
