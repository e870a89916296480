"""seed_repertoire: farthest-point spread over orientations, utilities from the same record."""

from __future__ import annotations

import math

import numpy as np
import pytest

from selfex_marl.agents import ORIGIN_ALPHA, PatternRecords, Repertoire, seed_repertoire
from selfex_marl.agents.seeding import with_pattern_expectations
from selfex_marl.agents.equations import orientation_distance

S = math.sqrt(0.5)
CLUSTER_CENTRES = np.array([[1.0, 0.0, 0.0, 0.0], [S, S, 0.0, 0.0], [S, 0.0, S, 0.0]])  # identity, 90° x, 90° y


def clustered(pattern: int, copies: int, rng: np.random.Generator, action: np.ndarray | None = None) -> PatternRecords:
    """Three tight clusters of orientations, ``copies`` records each, every ΔS distinct."""
    q = np.repeat(CLUSTER_CENTRES, copies, axis=0) + rng.normal(scale=1e-3, size=(3 * copies, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    order = rng.permutation(len(q))
    return PatternRecords(
        pattern=pattern,
        orientations=q[order],
        action=np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]) if action is None else action,
        observed_distance=0.01 * np.arange(len(q)) + pattern,  # distinct: identifies the record
        energy=1.0 + 0.05 * np.arange(len(q)),  # distinct too, within [0, 2]
    )


def cluster_of(q: np.ndarray) -> int:
    return int(np.argmin(orientation_distance(CLUSTER_CENTRES, q)))


@pytest.mark.parametrize("seed", range(5))
def test_one_antibody_per_cluster_whatever_the_start(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    records = [clustered(0, 6, rng), clustered(3, 6, rng)]
    rep = seed_repertoire(records, 3, np.random.default_rng(seed))
    assert isinstance(rep, Repertoire) and len(rep) == 6
    for block in (slice(0, 3), slice(3, 6)):  # patterns in the order given
        assert sorted(cluster_of(q) for q in rep.conditions[block]) == [0, 1, 2]


def test_utilities_come_from_the_chosen_record() -> None:
    rng = np.random.default_rng(7)
    action = np.array([[0.0, 0.5, -0.5], [0.0, 0.0, 0.0]])
    records = [clustered(2, 4, rng, action), clustered(4, 4, rng)]
    rep = seed_repertoire(records, 3, np.random.default_rng(1))
    for i in range(len(rep)):
        rec = records[i // 3]
        (k,) = np.flatnonzero(rec.observed_distance == rep.expected_distance[i])
        np.testing.assert_array_equal(rep.conditions[i], rec.orientations[k])
        assert rep.energy[i] == rec.energy[k]
    np.testing.assert_array_equal(rep.origin, [2, 2, 2, 4, 4, 4])
    np.testing.assert_array_equal(rep.actions[:3], np.broadcast_to(action, (3, 2, 3)))
    np.testing.assert_array_equal(rep.actions[3:], np.broadcast_to(records[1].action, (3, 2, 3)))


def test_no_record_picked_twice_among_duplicates() -> None:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))  # all identical: every distance is 0
    rec = PatternRecords(0, q, np.zeros((2, 3)), np.array([0.1, 0.2, 0.3, 0.4]), np.zeros(4))
    rep = seed_repertoire([rec], 4, np.random.default_rng(0))
    assert sorted(rep.expected_distance.tolist()) == [0.1, 0.2, 0.3, 0.4]


def test_deterministic_given_the_seed_and_start_drawn_from_rng() -> None:
    records = [clustered(0, 5, np.random.default_rng(3))]
    first = [seed_repertoire(records, 2, np.random.default_rng(s)).expected_distance.tolist() for s in range(8)]
    again = [seed_repertoire(records, 2, np.random.default_rng(s)).expected_distance.tolist() for s in range(8)]
    assert first == again
    assert len({tuple(f) for f in first}) > 1, "the starting record must depend on the rng"


def test_too_few_records_names_the_pattern() -> None:
    rng = np.random.default_rng(0)
    records = [clustered(0, 2, rng), clustered(3, 1, rng)]  # 6 and 3 records
    with pytest.raises(ValueError, match="pattern 3 has 3 records, 4 needed"):
        seed_repertoire(records, 4, rng)


def test_duplicate_patterns_and_empty_input_refused() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="distinct"):
        seed_repertoire([clustered(1, 2, rng), clustered(1, 2, rng)], 2, rng)
    with pytest.raises(ValueError, match="at least one pattern"):
        seed_repertoire([], 2, rng)


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("orientations", {"orientations": np.zeros((3, 3))}),
        ("action", {"action": np.zeros(3)}),
        ("energy", {"energy": np.zeros(2)}),
        ("pattern", {"pattern": -1}),
    ],
)
def test_pattern_records_validation(field: str, kwargs: dict) -> None:
    base = {
        "pattern": 0,
        "orientations": np.tile([1.0, 0.0, 0.0, 0.0], (3, 1)),
        "action": np.zeros((2, 3)),
        "observed_distance": np.zeros(3),
        "energy": np.zeros(3),
    }
    with pytest.raises(ValueError, match=f"PatternRecords.{field}"):
        PatternRecords(**{**base, **kwargs})


def test_pattern_expectations_replace_seeded_values_only() -> None:
    rep = Repertoire(
        conditions=np.tile([1.0, 0.0, 0.0, 0.0], (3, 1)), actions=np.zeros((3, 2, 3)),
        expected_distance=[0.5, 0.6, 0.7], energy=[0.0, 0.0, 0.0], origin=[1, 0, ORIGIN_ALPHA],
    )
    out = with_pattern_expectations(rep, [0.125, 0.25])
    np.testing.assert_array_equal(out.expected_distance, [0.25, 0.125, 0.7])  # origin 1, origin 0, α kept
    np.testing.assert_array_equal(rep.expected_distance, [0.5, 0.6, 0.7])  # the input is a value
