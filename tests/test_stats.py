"""Benchmark statistics: bootstrap median intervals, paired and unpaired tests."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import stats as scipy_stats

from kopt_gym.errors import InvalidArgumentError
from kopt_gym.stats import median_ci, paired_tests, unpaired_t


def test_median_interval_contains_the_median_and_narrows_with_more_data():
    rng = np.random.default_rng(0)
    small, large = rng.lognormal(size=10), rng.lognormal(size=1000)
    for x in (small, large):
        median, low, high = median_ci(x)
        assert low <= median <= high
        assert median == pytest.approx(np.median(x))
    assert np.diff(median_ci(large)[1:])[0] < np.diff(median_ci(small)[1:])[0]
    assert median_ci([0.3]) == (0.3, 0.3, 0.3)


def test_median_interval_is_robust_to_one_runaway():
    x = np.array([0.30, 0.31, 0.29, 0.32, 0.30, 0.28, 0.33, 0.31, 0.30, 490.0])
    median, low, high = median_ci(x)
    assert high < 1.0 and median == pytest.approx(0.305)


def test_paired_tests_see_a_consistent_small_drop_that_an_unpaired_test_misses():
    rng = np.random.default_rng(1)
    without = rng.uniform(0.2, 1.2, 20)  # spread much larger than the effect
    with_opt = without - 0.03 + rng.normal(0, 0.005, 20)
    paired = paired_tests(without, with_opt)
    assert paired["wilcoxon_p"] < 0.001 and paired["share_lower"] == 1.0
    assert paired["median_difference"] == pytest.approx(-0.03, abs=0.01)
    assert unpaired_t(without, with_opt) > 0.5
    assert paired["paired_t_p"] == pytest.approx(scipy_stats.ttest_rel(without, with_opt).pvalue)


def test_degenerate_and_bad_samples():
    assert paired_tests([1.0, 2.0], [1.0, 2.0])["wilcoxon_p"] == 1.0
    # a constant shift (0.1 off by rounding): no variance, the t-test's limit, and no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        shift = paired_tests([0.4, 0.5, 0.6, 0.7], [0.3, 0.4, 0.5, 0.6])
    assert shift["paired_t_p"] == 0.0 and shift["share_lower"] == 1.0
    with warnings.catch_warnings():  # scipy's own value for an exact shift (it warns)
        warnings.simplefilter("ignore")
        assert scipy_stats.ttest_rel([1.0, 2, 3], [0.0, 1, 2]).pvalue == 0.0
    assert unpaired_t([1.0], [2.0]) == 1.0
    with pytest.raises(InvalidArgumentError, match="equal sizes"):
        paired_tests([1.0, 2.0], [1.0])
    with pytest.raises(InvalidArgumentError, match="empty"):
        median_ci([])
