"""A small end-to-end push experiment: collection, KDE, kinematic optimisation, scoring."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy import stats

from predictors.kde import KDEConfig
from predictors.push_benchmark import BenchConfig, hidden_physics, run_object, t_tests


@pytest.mark.slow
def test_optimised_rollouts_interpenetrate_less_than_plain_ones(tmp_path):
    config = BenchConfig(train=4, test=2, seed=3, conditions=("kde", "kde_opt"),
                         kde=KDEConfig(bandwidth_scale=0.7))  # fmt: skip
    start = time.perf_counter()
    result = run_object("polyflap", config, tmp_path, log=lambda _: None)
    assert time.perf_counter() - start < 60
    plain, optimised = result["conditions"]["kde"], result["conditions"]["kde_opt"]
    assert optimised["penetrating_share"] < plain["penetrating_share"]
    assert optimised["penetration_mm"] < 1.0
    for condition in (plain, optimised):
        assert np.isfinite([condition[k] for k in ("err_track", "err_true", "pos_mm")]).all()
        assert condition["seconds_per_sim_second"] > 0
    # the datasets are kept and reused by the next run
    assert (tmp_path / "push_polyflap.h5").exists()


def test_hidden_physics_is_fixed_per_object_and_seed_and_not_the_default():
    a, b = hidden_physics("cylinder", 0), hidden_physics("cylinder", 0)
    assert a == b
    assert a != hidden_physics("cylinder", 1)
    assert a["mass"] != pytest.approx(0.2)


def test_t_tests_match_scipy():
    without = np.array([0.5, 0.6, 0.55, 0.7])
    with_opt = np.array([0.4, 0.45, 0.5, 0.52])
    p = t_tests(without, with_opt)
    assert p["unpaired"] == pytest.approx(stats.ttest_ind(without, with_opt).pvalue)
    assert p["paired"] == pytest.approx(stats.ttest_rel(without, with_opt).pvalue)
