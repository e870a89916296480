"""The intervals, the permutation p and net travel, by hand on constructed data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from selfex_marl.experiments.common import statistics
from selfex_marl.experiments.common.statistics import (
    crossed_difference_interval,
    crossed_interval,
    difference_interval,
    mean_interval,
    paired_difference_interval,
    permutation_p,
    ratio_interval,
)
from selfex_marl.experiments.common.tables import net_travel


def test_a_mean_interval_holds_the_mean_and_narrows_with_more_runs():
    rng = np.random.default_rng(1)
    few, many = rng.normal(2.0, 1.0, 10), rng.normal(2.0, 1.0, 400)
    small, large = mean_interval(few), mean_interval(many)
    assert small.mean == pytest.approx(few.mean())
    assert small.low < small.mean < small.high
    assert large.high - large.low < (small.high - small.low) / 3  # about 1/sqrt(40)
    # the standard error of 400 draws of sd 1 is 0.05: the 95 % interval is about ±0.1
    assert large.high - large.low == pytest.approx(2 * 1.96 * many.std(ddof=1) / 20, rel=0.1)


def test_one_run_or_equal_runs_give_a_point():
    assert mean_interval([0.25]).as_dict() == {"mean": 0.25, "low": 0.25, "high": 0.25}
    assert mean_interval([10.0] * 5) == mean_interval([10.0] * 5, seed=9)
    assert difference_interval([3.0, 3.0], [1.0]).as_dict() == {"mean": 2.0, "low": 2.0, "high": 2.0}


def test_the_same_seed_gives_the_same_numbers():
    a, b = [0.1, 0.4, 0.2, 0.3], [0.2, 0.1, 0.15]
    assert mean_interval(a, seed=3) == mean_interval(a, seed=3)
    assert difference_interval(a, b, seed=3) == difference_interval(a, b, seed=3)
    assert permutation_p(a, b, seed=3) == permutation_p(a, b, seed=3)
    wide = np.random.default_rng(0).normal(0.0, 1.0, 15)  # a seed matters where the means are many
    assert mean_interval(wide, seed=3) != mean_interval(wide, seed=4)


def test_a_clear_difference_has_a_small_p_on_its_side_only():
    a, b = [5.0, 5.2, 4.9, 5.1, 5.3, 5.0], [4.0, 4.1, 3.9, 4.2, 4.0, 3.8]
    # every shuffle that is not the observed split gives a smaller difference: p = 1/C(12, 6) + ...
    assert permutation_p(a, b) < 0.01
    assert permutation_p(b, a) > 0.99
    difference = difference_interval(a, b)
    assert difference.mean == pytest.approx(np.mean(a) - np.mean(b))
    assert 0 < difference.low < difference.mean < difference.high


def test_no_difference_gives_p_near_one_half_and_an_interval_about_zero():
    rng = np.random.default_rng(2)
    a = rng.normal(0.0, 1.0, 30)
    assert 0.4 < permutation_p(a, a.copy()) < 0.7  # ties count as "at least": a little over 1/2
    assert permutation_p([1.0, 1.0, 1.0], [1.0, 1.0]) == 1.0  # every shuffle ties
    difference = difference_interval(a, a.copy())
    assert difference.low < 0 < difference.high


def test_p_is_never_zero_and_bad_samples_are_named():
    assert permutation_p([9.0, 9.0], [0.0, 0.0], resamples=99) >= 1 / 100
    for bad, name in (([], "a:"), ([1.0, math.nan], "a:"), ([[1.0]], "a:")):
        with pytest.raises(ValueError, match=name):
            difference_interval(bad, [1.0])
    with pytest.raises(ValueError, match="b:.*finite"):
        permutation_p([1.0], [math.inf])


def test_net_travel_is_the_centre_s_start_to_end_distance_per_interval():
    # two cubes, 2 intervals = 4 steps; the centre goes 3 along x and 4 along z, then wiggles back
    # and forth on the way (the wiggle counts for avgΔS, not here)
    centre = [(0, 0), (5, 0), (1, 1), (-2, 6), (3, 4)]
    unit_xz = [[(x - 0.5, z), (x + 0.5, z)] for x, z in centre]
    record = {"unit_xz": unit_xz, "result": {"intervals": 2}}
    assert net_travel(record, edge=1.0) == pytest.approx(5 / 2)
    assert net_travel(record, edge=0.5) == pytest.approx(5.0)
    assert math.isnan(net_travel({"unit_xz": unit_xz[:1], "result": {"intervals": 0}}, edge=1.0))


def test_a_ratio_interval_pools_the_runs_and_leaves_out_resamples_without_a_denominator():
    # 3 escapes in 4 visits over three runs, one without a visit
    ratio = ratio_interval([1, 2, 0], [2, 2, 0])
    assert ratio.mean == 0.75 and 0.5 <= ratio.low <= ratio.mean <= ratio.high <= 1.0
    assert ratio_interval([1.0], [4.0]).as_dict() == {"mean": 0.25, "low": 0.25, "high": 0.25}
    with pytest.raises(ValueError, match="sum to 0"):
        ratio_interval([0, 0], [0, 0])
    with pytest.raises(ValueError, match="one denominator per numerator"):
        ratio_interval([1, 2], [3])


def test_kendall_tau_hand_values():
    assert statistics.kendall_tau([1, 2, 3], [10, 20, 30]) == pytest.approx(1.0)
    assert statistics.kendall_tau([1, 2, 3], [30, 20, 10]) == pytest.approx(-1.0)
    # pairs (0,1) concordant, (0,2) concordant, (1,2) discordant: (2 - 1) / 3
    assert statistics.kendall_tau([1, 2, 3], [1, 3, 2]) == pytest.approx(1 / 3)
    # Table 2's tie (Type2 = Type3): tau-b's denominator sqrt(10 * 9)
    tau = statistics.kendall_tau([5, 4, 3, 2, 1], [0.26, 0.21, 0.21, 0.33, 0.25])
    assert tau == pytest.approx((4 - 5) / math.sqrt(9 * 10))  # 4 concordant, 5 discordant, 1 tie in b
    with pytest.raises(ValueError, match="ties"):
        statistics.kendall_tau([1, 1], [1, 2])
    with pytest.raises(ValueError, match="length"):
        statistics.kendall_tau([1, 2], [1, 2, 3])


def test_a_paired_difference_resamples_the_pairs_by_hand():
    # differences 1 and 0: a resample's mean is 0 (both 0, 1/4), 0.5 (1/2) or 1 (1/4), so the 2.5th
    # and 97.5th percentiles are 0 and 1
    assert paired_difference_interval([1.0, 0.0], [0.0, 0.0]).as_dict() == {"mean": 0.5, "low": 0.0, "high": 1.0}
    # what the starts share cancels: b is a minus 0.5 on every start, a point, where unpaired groups spread
    a = [1.0, 2.0, 3.0, 4.0]
    assert paired_difference_interval(a, [x - 0.5 for x in a]).as_dict() == {"mean": 0.5, "low": 0.5, "high": 0.5}
    unpaired = difference_interval(a, [x - 0.5 for x in a])
    assert unpaired.mean == 0.5 and unpaired.low < -0.5 and unpaired.high > 1.5
    with pytest.raises(ValueError, match="as many values in a as in b, got 2 and 3"):
        paired_difference_interval([1.0, 2.0], [1.0, 2.0, 3.0])


def test_an_interval_over_training_seeds_and_starts_by_hand():
    # two policies, each the same on both starts (1 and 3): a resample draws both rows 1 (1/4), both 3 (1/4)
    # or one of each (1/2), its mean 1, 3 or 2: the interval is [1, 3] about the mean of the policies' means
    assert crossed_interval([[1.0, 1.0], [3.0, 3.0]]).as_dict() == {"mean": 2.0, "low": 1.0, "high": 3.0}
    # the starts resampled too: policies that agree, starts that differ
    assert crossed_interval([[1.0, 3.0], [1.0, 3.0]]).as_dict() == {"mean": 2.0, "low": 1.0, "high": 3.0}
    # one policy: the bootstrap over its starts, mean_interval's
    assert crossed_interval([[0.1, 0.4, 0.2]]).low == pytest.approx(mean_interval([0.1, 0.4, 0.2]).low, abs=0.02)
    with pytest.raises(ValueError, match="non-empty table"):
        crossed_interval([1.0, 2.0])


def test_a_crossed_difference_keeps_the_starts_paired():
    # every start 1 apart: whatever starts are drawn, for both tables at once, the difference is 1
    assert crossed_difference_interval([[1.0, 2.0, 5.0]], [[0.0, 1.0, 4.0]]).as_dict() == pytest.approx({
        "mean": 1.0, "low": 1.0, "high": 1.0})
    unpaired = difference_interval([1.0, 2.0, 5.0], [0.0, 1.0, 4.0])  # the starts resampled apart: wide
    assert unpaired.low < 0 and unpaired.high > 2
    # the policies of a: 1 and 3 on every start, against 0: as crossed_interval of a, shifted by 0
    assert crossed_difference_interval([[1.0, 1.0], [3.0, 3.0]], [[0.0, 0.0]]).as_dict() == {
        "mean": 2.0, "low": 1.0, "high": 3.0}
    with pytest.raises(ValueError, match="same starts"):
        crossed_difference_interval([[1.0, 2.0]], [[1.0]])
