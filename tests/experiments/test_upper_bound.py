"""The best fixed mix found: mixes of Table 1 columns, the L1 rule, the stopping rule, multi-start
scoring, and a tiny CMA-ES search that replays."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import limit_l1
from selfex_marl.experiments.common import statistics
from selfex_marl.experiments.fixed_mix import study as fixed_mix
from selfex_marl.patterns import PATTERN_NAMES, TABLE_1_ENERGY, pattern_actions
from selfex_marl.runtime.executor import LocalExecutor

JITTERED = CreatureConfig(n_units=4, reset_noise_scale=1.0)


def test_a_pure_mix_is_its_pattern_and_costs_table_1s_energy() -> None:
    for p, name in enumerate(PATTERN_NAMES):
        forces = fixed_mix.mix_forces(np.full(10, p), 10)
        np.testing.assert_array_equal(forces, pattern_actions(name))
        assert fixed_mix.energy_of(forces) == TABLE_1_ENERGY[name]


def test_a_greedy_mix_costs_10() -> None:
    # units 0-9 playing Type2, Type1, Type3, Type3, Type5, Type4, Type1, Type4, Type4, Type4:
    # 2 + 1 + 1 + 1 + 1 + 0 + 1 + 1 + 1 + 1 = 10 energy units per interval
    names = ["Type2", "Type1", "Type3", "Type3", "Type5", "Type4", "Type1", "Type4", "Type4", "Type4"]
    forces = fixed_mix.mix_forces(np.array([PATTERN_NAMES.index(n) for n in names]), 10)
    assert fixed_mix.energy_of(forces) == 10.0


def test_l1_limit_by_hand() -> None:
    # (0.5, −1, 0.5) has L1 2 -> halved; (0.25, 0, 0) is kept
    np.testing.assert_array_equal(limit_l1(np.array([[0.5, -1.0, 0.5], [0.25, 0.0, 0.0]])),
                                  [[0.25, -0.5, 0.25], [0.25, 0.0, 0.0]])


def test_columns_decode_rounds_and_clips() -> None:
    candidate = fixed_mix.decode(np.array([-0.4, 1.6, 9.0]), "columns", 3)
    assert candidate.assignment == (0, 2, 4)


def test_forces_decode_scales_a_controller_over_the_budget_down_to_it() -> None:
    # every phase at L1 1 (after the per-phase limit): 10 units x 2 phases = 20 > 10, halved
    x = np.tile([2.0, 0.0, 0.0], 20)
    candidate = fixed_mix.decode(x, "forces", 10)
    assert candidate.energy == pytest.approx(fixed_mix.ENERGY_BUDGET)
    np.testing.assert_allclose(candidate.forces[..., 0], 0.5)
    under = fixed_mix.decode(np.full(60, 0.01), "forces", 10)  # L1 0.03 per phase: 0.6 in all, kept
    np.testing.assert_allclose(under.forces, 0.01)


def test_the_last_quarters_improvement_by_hand() -> None:
    # 8 evaluations: the last quarter is evaluations 7-8, compared with the best after 6 (0.26)
    best = [0.10, 0.20, 0.25, 0.25, 0.26, 0.26, 0.26, 0.30]
    assert statistics.improvement_over_last_quarter(best) == pytest.approx(0.04)
    # 7 evaluations: ceil(7/4) = 2, so against the best after 5 (0.26): no gain
    assert statistics.improvement_over_last_quarter(best[:7]) == 0.0
    # 5 evaluations: ceil(5/4) = 2, the best after 3 is 0.25, after 5 0.26
    assert statistics.improvement_over_last_quarter(best[:5]) == pytest.approx(0.01)
    # nothing feasible before the last quarter: an infinite gain; nothing feasible at all: undefined
    assert statistics.improvement_over_last_quarter([-math.inf, -math.inf, -math.inf, 0.1]) == math.inf
    assert statistics.improvement_over_last_quarter([0.2]) == math.inf
    assert math.isnan(statistics.improvement_over_last_quarter([-math.inf] * 4))


def test_it_stalls_when_the_last_quarter_gains_no_more_than_the_noise() -> None:
    best = [0.10, 0.20, 0.25, 0.25, 0.26, 0.26, 0.26, 0.30]
    assert not statistics.stalled(best, noise=0.03, min_evaluations=0)  # gained 0.04 > 0.03
    assert statistics.stalled(best, noise=0.05, min_evaluations=0)  # 0.04 <= 0.05
    assert not statistics.stalled(best, noise=0.05, min_evaluations=9)  # too few evaluations to judge
    assert statistics.stalled(best[:7], noise=0.0, min_evaluations=7)  # no gain, and no noise: one start
    assert not statistics.stalled([-math.inf] * 8, noise=0.0, min_evaluations=0)  # nothing feasible yet


def test_the_standard_error_by_hand() -> None:
    # values 1, 2, 3: σ (ddof 1) = 1, over √3
    assert statistics.standard_error([1.0, 2.0, 3.0]) == pytest.approx(1 / math.sqrt(3))
    assert statistics.standard_error([0.4]) == 0.0


def record(avg_delta_s: float, start_x: float, end_x: float, intervals: int = 2) -> dict:
    """A run record whose centre moves from ``start_x`` to ``end_x`` along x (two cubes)."""
    xz = np.zeros((2 * intervals + 1, 2, 2))
    xz[:, :, 0] = np.linspace(start_x, end_x, 2 * intervals + 1)[:, None]
    return {"result": {"avg_delta_s": avg_delta_s, "energy": 10.0, "intervals": intervals}, "unit_xz": xz.tolist()}


def test_a_candidate_scores_the_mean_over_its_starts_and_its_net_travel_beside_it() -> None:
    # starts: avgΔS 0.2 and 0.4; the centre travels 1 and 3 edges in 2 intervals: 0.5 and 1.5 per interval
    scored = fixed_mix.measure([record(0.2, 0.0, 1.0), record(0.4, 5.0, 8.0)], edge=1.0)
    assert scored["avg_delta_s"] == pytest.approx(0.3)
    assert scored["avg_delta_s_se"] == pytest.approx(math.sqrt(0.02) / math.sqrt(2))  # σ 0.1414 over √2
    assert scored["net_travel"] == pytest.approx(1.0)
    assert scored["per_start"]["net_travel"] == pytest.approx([0.5, 1.5])
    assert scored["energy"] == 10.0
    halved = fixed_mix.measure([record(0.2, 0.0, 1.0)], edge=2.0)  # lengths in cube edges
    assert (halved["avg_delta_s"], halved["net_travel"], halved["avg_delta_s_se"]) == (0.1, 0.25, 0.0)


def test_forces_search_runs_its_start_first_and_never_ends_below_it(tmp_path) -> None:
    physics = CreatureConfig(n_units=4)
    start = fixed_mix.mix_forces(np.full(4, PATTERN_NAMES.index("Type2")), 4)  # EnC_tot 8 <= 10
    (tmp_path / "alone").mkdir()
    with LocalExecutor(2) as executor:
        result = fixed_mix.search(physics, executor, tmp_path, fixed_mix.Settings(
            mode="forces", evaluations=3, min_evaluations=3, intervals=2, start_noise=0.0), start=start, progress=False)
        alone = fixed_mix.search(physics, executor, tmp_path / "alone", fixed_mix.Settings(
            mode="forces", evaluations=1, min_evaluations=1, intervals=2, start_noise=0.0), start=start, progress=False)
    np.testing.assert_array_equal(alone["best"]["forces"], start)  # one run: the start itself
    assert result["best"]["avg_delta_s"] >= alone["best"]["avg_delta_s"]
    assert result["best"]["energy"] <= fixed_mix.ENERGY_BUDGET + 1e-9
    assert result["starts"] == [100]  # the plain start: every seed the same, one run per candidate


def test_a_columns_search_runs_its_start_first(tmp_path) -> None:
    start = fixed_mix.mix_forces(np.array([1, 0, 2, 3]), 4)  # Type2, Type1, Type3, Type4: EnC_tot 5
    with LocalExecutor(2) as executor:
        result = fixed_mix.search(JITTERED, executor, tmp_path, fixed_mix.Settings(
            starts=(0, 1), evaluations=2, min_evaluations=2, intervals=1), start=start, progress=False)
    assert result["convergence"][0]["best_energy"] == fixed_mix.energy_of(start) == 5.0  # the start, first
    with pytest.raises(ValueError, match="not a mix of Table 1's columns"):
        fixed_mix.search(JITTERED, LocalExecutor(1), tmp_path, start=np.full((4, 2, 3), 0.1))


def test_a_search_over_starts_plays_every_candidate_from_each_and_replays_from_its_runs(tmp_path) -> None:
    with LocalExecutor(2) as executor:
        settings = fixed_mix.Settings(starts=(3, 5), evaluations=3, min_evaluations=3, intervals=2)
        result = fixed_mix.search(JITTERED, executor, tmp_path, settings, progress=False)
        files = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.json")}
        again = fixed_mix.search(JITTERED, executor, tmp_path, settings, progress=False)
    assert result["evaluations"] == 3 and len(files) == 6  # 3 candidates x 2 starts
    best = result["best"]
    assert best["energy"] <= fixed_mix.ENERGY_BUDGET and best["assignment"] and len(best["runs"]) == 2
    assert best["avg_delta_s"] == pytest.approx(np.mean(best["per_start"]["avg_delta_s"]))
    assert len(set(best["per_start"]["avg_delta_s"])) == 2  # two starts, two runs that differ
    assert [p["evaluation"] for p in result["convergence"]] == [1, 2, 3]
    assert result["convergence"][-1]["best"] == best["avg_delta_s"]
    assert all(a["best"] <= b["best"] for a, b in zip(result["convergence"], result["convergence"][1:]))
    assert again["best"] == best and again["convergence"] == result["convergence"]
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.json")} == files  # nothing run again
    rows = list(csv.DictReader(io.StringIO(fixed_mix.convergence_csv(result))))
    assert [float(r["best"]) for r in rows] == pytest.approx([p["best"] for p in result["convergence"]], rel=1e-5)


def test_the_search_stops_when_it_stalls_and_says_so(tmp_path) -> None:
    # at most 30 evaluations, judged from the first: a mix that the next quarter does not beat stops it
    with LocalExecutor(2) as executor:
        result = fixed_mix.search(JITTERED, executor, tmp_path, fixed_mix.Settings(
            starts=(0, 1), evaluations=30, min_evaluations=1, intervals=1), progress=False)
    stop = result["stop"]
    assert stop["reason"] == "stalled" and result["evaluations"] < 30
    assert stop["improvement_over_last_quarter"] <= stop["noise"] == result["best"]["avg_delta_s_se"]


def test_net_travel_can_be_the_objective(tmp_path) -> None:
    with LocalExecutor(2) as executor:
        result = fixed_mix.search(JITTERED, executor, tmp_path, fixed_mix.Settings(
            objective="net_travel", starts=(0, 1), evaluations=3, min_evaluations=3, intervals=2), progress=False)
    assert result["objective"] == "net_travel"
    assert result["convergence"][-1]["best"] == result["best"]["net_travel"]
    assert max(p["value"] for p in result["convergence"] if p["value"] is not None) == result["best"]["net_travel"]


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"mode": "random"}, "--mode must be one of"),
    ({"objective": "speed"}, "--objective must be one of"),
    ({"starts": ()}, "--starts must be distinct ints >= 0"),
    ({"starts": (1, 1)}, "--starts must be distinct ints >= 0"),
    ({"evaluations": 0}, "--evaluations must be an int >= 1, got 0"),
    ({"seed": -1}, "--seed must be an int >= 0, got -1"),
    ({"start_noise": 1.5}, r"--start-noise must be a number in \[0, 1\], got 1.5"),
    ({"evaluations": 5, "min_evaluations": 6}, r"--min-evaluations \(6\) must be <= --evaluations \(5\)"),
])
def test_bad_settings_are_named(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        fixed_mix.Settings(**kwargs)
