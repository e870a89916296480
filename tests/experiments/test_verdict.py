"""The headline judged on intervals, on constructed runs."""

from __future__ import annotations

import numpy as np
import pytest

from selfex_marl.experiments.common.verdict import FAILS, HOLDS, UNDECIDED, compare, format_verdict, headline, verdict


def runs(energy, avg_delta_s, net_travel=None):
    return {"energy": list(energy), "avg_delta_s": list(avg_delta_s),
            "net_travel": list(avg_delta_s if net_travel is None else net_travel)}


PATTERNS = {  # deterministic patterns from one start: one run each; Type3 the cheapest
    "Type3": runs([10.0], [0.14]),
    "Type2": runs([15.0], [0.42]),
}
NOISE = np.linspace(-0.02, 0.02, 12)


def test_a_sure_lead_at_no_more_energy_holds():
    selfex = runs(10.0 + NOISE, 0.6 + NOISE)
    judged = headline(selfex, PATTERNS)
    assert judged["avg_delta_s_above_every_pattern"] == judged["energy_within_limit"] == judged["headline"] == HOLDS
    assert judged["cheapest_pattern"] == "Type3" and judged["energy_limit"] == pytest.approx(10.2)
    assert judged["best_pattern"] == "Type2"
    assert judged["avg_delta_s_lead_over_best_pattern"]["mean"] == pytest.approx(0.18)


def test_one_pattern_surely_ahead_fails_however_cheap():
    selfex = runs(9.0 + NOISE, 0.3 + NOISE)  # above Type3, below Type2
    judged = headline(selfex, PATTERNS)
    assert judged["avg_delta_s_above_every_pattern"] == FAILS and judged["energy_within_limit"] == HOLDS
    assert judged["headline"] == FAILS
    assert judged["avg_delta_s_lead_over_best_pattern"]["high"] < 0


def test_overlapping_intervals_leave_it_undecided():
    selfex = runs(10.2 + 10 * NOISE, 0.42 + 10 * NOISE)  # energy and avgΔS both straddle the bar
    judged = headline(selfex, PATTERNS)
    assert judged["avg_delta_s_above_every_pattern"] == judged["energy_within_limit"] == UNDECIDED
    assert judged["headline"] == UNDECIDED
    costly = headline(runs(12.0 + NOISE, 0.42 + 10 * NOISE), PATTERNS)
    assert costly["energy_within_limit"] == FAILS and costly["headline"] == FAILS


def test_energy_p_is_on_the_smaller_side():
    cheaper = compare([9.0, 9.1, 9.2, 8.9], [10.0, 10.1, 10.0], "energy")
    assert cheaper["alternative"] == "SelfEx smaller" and cheaper["p"] < 0.05
    assert cheaper["difference"]["high"] < 0
    farther = compare([0.5, 0.52, 0.49, 0.51], [0.2, 0.21, 0.19], "avg_delta_s")
    assert farther["alternative"] == "SelfEx larger" and farther["p"] < 0.05


def test_verdict_covers_every_pair_and_skips_rows_without_runs():
    selfex = runs(10.0 + NOISE, 0.6 + NOISE)
    result = verdict({"SelfEx": selfex, **PATTERNS}, ["SelfEx", "SelfEx-best"], ["Type3", "Type2", "Type9"])
    assert [(c["selfex"], c["pattern"]) for c in result["comparisons"]] == [("SelfEx", "Type3"), ("SelfEx", "Type2")]
    assert list(result["headline"]) == ["SelfEx"] and result["runs"] == {"Type3": 1, "Type2": 1, "SelfEx": 12}
    assert result["method"]["resamples"] == 10_000
    text = format_verdict(result)
    assert "| SelfEx | Type2 | +0.180 [" in text and "| SelfEx | holds | holds | holds | holds |" in text
