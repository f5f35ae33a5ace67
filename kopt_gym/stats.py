"""Statistics the benchmarks report: medians with bootstrap intervals, paired and unpaired tests.

Benchmarks compare conditions over a handful of test episodes whose errors are skewed (one
runaway episode drags a mean). So they report the median with a percentile-bootstrap 95 %
interval (:func:`median_ci`, ``scipy.stats.bootstrap``), and test differences with the paired
Wilcoxon signed-rank test where the same episodes were predicted by both conditions
(:func:`paired_tests`), beside the paper's unpaired two-tailed t-test (:func:`unpaired_t`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from kopt_gym.errors import InvalidArgumentError

__all__ = ["median_ci", "paired_tests", "unpaired_t"]


def _sample(values, name: str = "values") -> np.ndarray:
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        raise InvalidArgumentError(f"{name} is empty; a statistic needs at least one sample")
    return x


def median_ci(values, confidence: float = 0.95, n_resamples: int = 4000,
              seed: int = 0) -> tuple[float, float, float]:  # fmt: skip
    """``(median, low, high)``: the sample median and its percentile-bootstrap interval.

    Infinite values (a diverged rollout) count as larger than every finite one, as they should
    for a median; with a single sample the interval is that sample.
    """
    x = _sample(values)
    median = float(np.median(x))
    if x.size < 2 or np.all(x == x[0]):
        return median, median, median
    res = stats.bootstrap((x,), np.median, confidence_level=confidence, n_resamples=n_resamples,
                          method="percentile", rng=np.random.default_rng(seed))  # fmt: skip
    return median, float(res.confidence_interval.low), float(res.confidence_interval.high)


def paired_tests(a, b) -> dict[str, float]:
    """Two-sided tests that paired samples ``a`` and ``b`` differ: Wilcoxon signed-rank and
    the paired t-test; also the median of ``b - a`` and the share of pairs with ``b < a``.

    Differences that are one constant shift (equal to rounding) have no variance: the t
    statistic is infinite and ``paired_t_p`` is its limit, 0 (scipy's value for an exactly
    constant shift, which it returns with a precision-loss warning)."""
    x, y = _sample(a, "a"), _sample(b, "b")
    if x.shape != y.shape:
        raise InvalidArgumentError(f"paired samples need equal sizes, got {x.size} and {y.size}")
    diff = y - x
    out = {"median_difference": float(np.median(diff)), "share_lower": float(np.mean(diff < 0))}
    if x.size < 2 or np.all(diff == 0):
        return {**out, "wilcoxon_p": 1.0, "paired_t_p": 1.0}
    out["wilcoxon_p"] = float(stats.wilcoxon(x, y).pvalue)
    if np.all(np.isfinite(diff)) and np.ptp(diff) <= 1e-12 * np.max(np.abs(diff)):
        return {**out, "paired_t_p": 0.0}
    t = stats.ttest_rel(x, y).pvalue
    out["paired_t_p"] = float(t) if math.isfinite(t) else 1.0
    return out


def unpaired_t(a, b) -> float:
    """Two-tailed unpaired t-test p-value (the paper's test), 1.0 when undefined."""
    x, y = _sample(a, "a"), _sample(b, "b")
    if x.size < 2 or y.size < 2:
        return 1.0
    p = stats.ttest_ind(x, y).pvalue
    return float(p) if math.isfinite(p) else 1.0
