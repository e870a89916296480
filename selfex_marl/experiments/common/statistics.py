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
* **Interval of a paired difference** (:func:`paired_difference_interval`: ``a[i]`` and
  ``b[i]`` from the same start): the percentile bootstrap of the per-pair differences
  ``a[i] − b[i]``, the pairs resampled, so what the starts share cancels.
* **Interval over training seeds and starts** (:func:`crossed_interval`, and
  :func:`crossed_difference_interval` for two groups on the same starts): a table of
  values, one row per policy (training seed) and one column per start, every policy on
  every start. Each resample draws the rows with replacement and, apart, the columns with
  replacement (the same columns for every row, and for both groups of a difference, so
  the starts stay paired), and takes the mean of the drawn cells; the estimate is the
  mean of the table, the mean over policies of each policy's mean over the starts.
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
from typing import Any, Sequence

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


def _finite(values: Any, name: str, ndim: int, what: str) -> np.ndarray:
    """``values`` as a float array, refused unless non-empty, of ``ndim`` dimensions and finite."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != ndim or array.size == 0:
        raise ValueError(f"{name}: need a non-empty {what}, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: every value must be finite, got {array.tolist()}")
    return array


def _sample(values: Sequence[float], name: str) -> np.ndarray:
    return _finite(values, name, 1, "list of numbers")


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


def paired_difference_interval(a: Sequence[float], b: Sequence[float], seed: int = 0,
                               resamples: int = RESAMPLES) -> Interval:
    """``mean(a − b)`` over pairs (``a[i]`` and ``b[i]`` from the same start) and its 95 %
    percentile-bootstrap interval: the per-pair differences resampled (:func:`mean_interval` of them).

    Raises:
        ValueError: a list is empty or holds a non-finite number, or the lists differ in length.
    """
    first, second = _sample(a, "a"), _sample(b, "b")
    if first.size != second.size:
        raise ValueError(f"a paired difference needs as many values in a as in b, got {first.size} and {second.size}")
    return mean_interval(first - second, seed, resamples)


def _table(values: Sequence[Sequence[float]], name: str) -> np.ndarray:
    return _finite(values, name, 2, "table (policies x starts)")


def _crossed_means(rng: np.random.Generator, table: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Each resample's mean of ``table`` over rows drawn here and the given ``columns`` (resamples, starts)."""
    rows = rng.integers(0, table.shape[0], size=(columns.shape[0], table.shape[0]))
    return table[rows[:, :, None], columns[:, None, :]].mean(axis=(1, 2))


def crossed_interval(values: Sequence[Sequence[float]], seed: int = 0, resamples: int = RESAMPLES) -> Interval:
    """The mean of a table of policies (rows) × starts (columns) and its 95 % percentile-bootstrap
    interval over both: rows and columns resampled apart (the module's docstring).

    Raises:
        ValueError: the table is empty, ragged or holds a non-finite number.
    """
    table = _table(values, "values")
    rng = np.random.default_rng(seed)
    columns = rng.integers(0, table.shape[1], size=(resamples, table.shape[1]))
    return Interval(float(table.mean()), *_bounds(_crossed_means(rng, table, columns)))


def crossed_difference_interval(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]], seed: int = 0,
                                resamples: int = RESAMPLES) -> Interval:
    """``mean(a) − mean(b)`` of two tables of policies × the same starts (column ``j`` of both
    from start ``j``) and its 95 % percentile-bootstrap interval: each table's rows resampled on
    their own, the columns drawn once per resample for both (the starts paired).

    Raises:
        ValueError: a table is empty, ragged or holds a non-finite number, or the tables'
            starts (columns) differ in number.
    """
    first, second = _table(a, "a"), _table(b, "b")
    if first.shape[1] != second.shape[1]:
        raise ValueError(f"both tables need the same starts (columns), got {first.shape[1]} and {second.shape[1]}")
    rng = np.random.default_rng(seed)
    columns = rng.integers(0, first.shape[1], size=(resamples, first.shape[1]))
    differences = _crossed_means(rng, first, columns) - _crossed_means(rng, second, columns)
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
