"""Intervals and tests for comparing controllers over runs: small, pure, numpy only.

Choices, fixed here so every table states the same thing:

* **Interval of a mean**: the percentile bootstrap. Resample the runs with replacement
  :data:`RESAMPLES` times, take each resample's mean, and report the 2.5th and 97.5th
  percentiles of those means (95 %). With one run, or runs that all agree, the interval
  is the single value.
* **Interval of a ratio of sums** (escapes per visit, pooled over runs): the same
  bootstrap over runs, each resample's ratio of its sums; resamples whose denominators
  sum to 0 (no visit drawn) are left out, so the interval is conditional on there being one.
* **Interval of a difference of means** (``a − b``): the same, resampling each group on
  its own (the groups are independent runs, unpaired).
* **One-sided p**: a permutation test of the difference of means. Pool both groups,
  shuffle :data:`RESAMPLES` times, and count the shuffles whose difference is at least
  the observed one; ``p = (count + 1) / (RESAMPLES + 1)`` (so never 0).
* **Stall of a search** (:func:`stalled`; the fixed-mix search stops on it, the constrained
  search reports it): the best value's gain over the last quarter of the evaluations
  (``ceil(n/4)`` of ``n``) at most the noise of that best value.
* **Agreement of two rankings**: Kendall's τ-b (:func:`kendall_tau`), ties counted as τ-b does.

Every function takes a ``seed`` for its :class:`numpy.random.Generator`: the same data
and seed give the same interval and p, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

RESAMPLES = 10_000
"""Bootstrap resamples and permutation shuffles."""
LEVEL = 0.95
"""Coverage of every interval."""


@dataclass(frozen=True)
class Interval:
    """An estimate and its interval."""

    mean: float
    low: float
    high: float

    def as_dict(self) -> dict[str, float]:
        """``{"mean", "low", "high"}``, for JSON."""
        return {"mean": self.mean, "low": self.low, "high": self.high}


def _sample(values: Sequence[float], name: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f"{name}: need a non-empty list of numbers, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: every value must be finite, got {array.tolist()}")
    return array


def _bounds(estimates: np.ndarray) -> tuple[float, float]:
    tail = 100 * (1 - LEVEL) / 2
    low, high = np.percentile(estimates, [tail, 100 - tail])
    return float(low), float(high)


def _resampled_means(rng: np.random.Generator, values: np.ndarray, resamples: int) -> np.ndarray:
    return values[rng.integers(0, values.size, size=(resamples, values.size))].mean(axis=1)


def mean_interval(values: Sequence[float], seed: int = 0, resamples: int = RESAMPLES) -> Interval:
    """The mean of ``values`` and its 95 % percentile-bootstrap interval.

    Raises:
        ValueError: ``values`` is empty or holds a non-finite number.
    """
    sample = _sample(values, "values")
    means = _resampled_means(np.random.default_rng(seed), sample, resamples)
    return Interval(float(sample.mean()), *_bounds(means))


def ratio_interval(numerators: Sequence[float], denominators: Sequence[float], seed: int = 0,
                   resamples: int = RESAMPLES) -> Interval:
    """``sum(numerators) / sum(denominators)`` (one pair per run) and its 95 % bootstrap interval
    over runs; resamples whose denominators sum to 0 are left out.

    Raises:
        ValueError: the lists are empty, differ in length, hold a non-finite number, or the
            denominators sum to 0 (the ratio is undefined).
    """
    top, bottom = _sample(numerators, "numerators"), _sample(denominators, "denominators")
    if top.size != bottom.size:
        raise ValueError(f"need one denominator per numerator, got {top.size} and {bottom.size}")
    if bottom.sum() == 0:
        raise ValueError("the denominators sum to 0: the ratio is undefined")
    picks = np.random.default_rng(seed).integers(0, top.size, size=(resamples, top.size))
    sums = bottom[picks].sum(axis=1)
    defined = sums != 0
    return Interval(float(top.sum() / bottom.sum()), *_bounds(top[picks].sum(axis=1)[defined] / sums[defined]))


def difference_interval(a: Sequence[float], b: Sequence[float], seed: int = 0,
                        resamples: int = RESAMPLES) -> Interval:
    """``mean(a) − mean(b)`` and its 95 % percentile-bootstrap interval (groups resampled apart).

    Raises:
        ValueError: a group is empty or holds a non-finite number.
    """
    first, second = _sample(a, "a"), _sample(b, "b")
    rng = np.random.default_rng(seed)
    differences = _resampled_means(rng, first, resamples) - _resampled_means(rng, second, resamples)
    return Interval(float(first.mean() - second.mean()), *_bounds(differences))


def permutation_p(a: Sequence[float], b: Sequence[float], seed: int = 0, resamples: int = RESAMPLES) -> float:
    """One-sided permutation p of ``mean(a) > mean(b)``: small when ``a`` is larger.

    Swap the arguments for the other side.

    Raises:
        ValueError: a group is empty or holds a non-finite number.
    """
    first, second = _sample(a, "a"), _sample(b, "b")
    pooled = np.concatenate([first, second])
    observed = first.mean() - second.mean()
    rng = np.random.default_rng(seed)
    order = rng.permuted(np.broadcast_to(pooled, (resamples, pooled.size)), axis=1)
    shuffled = order[:, :first.size].mean(axis=1) - order[:, first.size:].mean(axis=1)
    # a tolerance, so that a shuffle equal to the observed difference up to rounding counts
    count = int(np.sum(shuffled >= observed - 1e-12 * max(1.0, abs(observed))))
    return (count + 1) / (resamples + 1)


def kendall_tau(a: Sequence[float], b: Sequence[float]) -> float:
    """Kendall's τ-b rank correlation of two equally long sequences (ties counted as in τ-b).

    Raises:
        ValueError: the lengths differ or are below 2, or one sequence is all ties.
    """
    if len(a) != len(b) or len(a) < 2:
        raise ValueError(f"need two sequences of the same length >= 2, got {len(a)} and {len(b)}")
    concordant = discordant = ties_a = ties_b = 0
    for i in range(len(a)):
        for j in range(i + 1, len(a)):
            da, db = np.sign(a[i] - a[j]), np.sign(b[i] - b[j])
            if da == 0 and db == 0:
                continue
            if da == 0:
                ties_a += 1
            elif db == 0:
                ties_b += 1
            elif da == db:
                concordant += 1
            else:
                discordant += 1
    denominator = math.sqrt((concordant + discordant + ties_a) * (concordant + discordant + ties_b))
    if denominator == 0:
        raise ValueError("one sequence is all ties: τ is undefined")
    return (concordant - discordant) / denominator


def standard_error(values: Sequence[float]) -> float:
    """σ (ddof = 1) over √len of ``values``: the noise of their mean; 0 for one value."""
    return float(np.std(values, ddof=1) / math.sqrt(len(values))) if len(values) > 1 else 0.0


def improvement_over_last_quarter(best: Sequence[float]) -> float:
    """``best[-1] − best[n − ceil(n/4) − 1]``, ``best[k−1]`` the best value after ``k`` evaluations
    (−inf while none was feasible): what the last quarter of the evaluations added; inf when
    nothing feasible came before it, NaN when nothing is feasible yet."""
    n = len(best)
    before = best[n - math.ceil(n / 4) - 1] if n > 1 else -math.inf
    if best[-1] == -math.inf:
        return math.nan
    return best[-1] - before


def stalled(best: Sequence[float], noise: float, min_evaluations: int) -> bool:
    """The stall rule of the searches: at least ``min_evaluations`` evaluated and the last
    quarter's improvement (:func:`improvement_over_last_quarter`) at most ``noise``."""
    return len(best) >= max(min_evaluations, 1) and improvement_over_last_quarter(best) <= noise
