"""The upper bound: mixes of Table 1 columns, the L1 rule, and a tiny CMA-ES search that replays."""

from __future__ import annotations

import numpy as np
import pytest

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import limit_l1
from selfex_marl.experiments import upper_bound
from selfex_marl.patterns import PATTERN_NAMES, TABLE_1_ENERGY, pattern_actions
from selfex_marl.runtime.executor import LocalExecutor


def test_a_pure_mix_is_its_pattern_and_costs_table_1s_energy() -> None:
    for p, name in enumerate(PATTERN_NAMES):
        forces = upper_bound.mix_forces(np.full(10, p), 10)
        np.testing.assert_array_equal(forces, pattern_actions(name))
        assert upper_bound.energy_of(forces) == TABLE_1_ENERGY[name]


def test_the_issues_greedy_mix_costs_10() -> None:
    # units 0-9 playing Type2, Type1, Type3, Type3, Type5, Type4, Type1, Type4, Type4, Type4:
    # 2 + 1 + 1 + 1 + 1 + 0 + 1 + 1 + 1 + 1 = 10 energy units per interval
    names = ["Type2", "Type1", "Type3", "Type3", "Type5", "Type4", "Type1", "Type4", "Type4", "Type4"]
    forces = upper_bound.mix_forces(np.array([PATTERN_NAMES.index(n) for n in names]), 10)
    assert upper_bound.energy_of(forces) == 10.0


def test_l1_limit_by_hand() -> None:
    # (0.5, −1, 0.5) has L1 2 -> halved; (0.25, 0, 0) is kept
    np.testing.assert_array_equal(limit_l1(np.array([[0.5, -1.0, 0.5], [0.25, 0.0, 0.0]])),
                                  [[0.25, -0.5, 0.25], [0.25, 0.0, 0.0]])


def test_columns_decode_rounds_and_clips() -> None:
    candidate = upper_bound.decode(np.array([-0.4, 1.6, 9.0]), "columns", 3)
    assert candidate.assignment == (0, 2, 4)


def test_forces_decode_scales_a_controller_over_the_budget_down_to_it() -> None:
    # every phase at L1 1 (after the per-phase limit): 10 units x 2 phases = 20 > 10, halved
    x = np.tile([2.0, 0.0, 0.0], 20)
    candidate = upper_bound.decode(x, "forces", 10)
    assert candidate.energy == pytest.approx(upper_bound.ENERGY_BUDGET)
    np.testing.assert_allclose(candidate.forces[..., 0], 0.5)
    under = upper_bound.decode(np.full(60, 0.01), "forces", 10)  # L1 0.03 per phase: 0.6 in all, kept
    np.testing.assert_allclose(under.forces, 0.01)


def test_forces_search_runs_its_start_first_and_never_ends_below_it(tmp_path) -> None:
    physics = CreatureConfig(n_units=4)
    start = upper_bound.mix_forces(np.full(4, PATTERN_NAMES.index("Type2")), 4)  # EnC_tot 8 <= 10
    (tmp_path / "alone").mkdir()
    with LocalExecutor(2) as executor:
        result = upper_bound.search(physics, executor, tmp_path, mode="forces", evaluations=3, intervals=2,
                                    start=start, progress=False)
        alone = upper_bound.search(physics, executor, tmp_path / "alone", mode="forces", evaluations=1,
                                   intervals=2, start=start, progress=False)
    np.testing.assert_array_equal(alone["best"]["forces"], start)  # one run: the start itself
    assert result["best"]["avg_delta_s"] >= alone["best"]["avg_delta_s"]
    assert result["best"]["energy"] <= upper_bound.ENERGY_BUDGET + 1e-9


def test_tiny_search_finds_a_feasible_mix_and_replays_from_its_runs(tmp_path) -> None:
    physics = CreatureConfig(n_units=4)
    with LocalExecutor(2) as executor:
        result = upper_bound.search(physics, executor, tmp_path, evaluations=4, intervals=2, progress=False)
        files = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.json")}
        again = upper_bound.search(physics, executor, tmp_path, evaluations=4, intervals=2, progress=False)
    assert result["evaluations"] == 4 and len(files) == 4
    assert result["best"]["energy"] <= upper_bound.ENERGY_BUDGET and result["best"]["assignment"]
    assert again["best"] == result["best"]
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.json")} == files  # nothing run again


def test_bad_mode_is_named(tmp_path) -> None:
    with pytest.raises(ValueError, match="mode"):
        upper_bound.search(CreatureConfig(n_units=4), LocalExecutor(1), tmp_path, mode="random")
