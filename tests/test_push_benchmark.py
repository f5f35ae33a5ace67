"""A small end-to-end push experiment: collection, every condition, exact scoring, statistics."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from kopt_gym.io import to_jsonable
from predictors.kde import KDEConfig
from predictors.push_benchmark import (
    CONDITIONS,
    BenchConfig,
    correction_effect,
    hidden_physics,
    run_job,
)

SMALL_KDE = {"selection_pushes": 1, "selection_horizon": 40, "bandwidth_grid": (0.7,)}


@pytest.mark.slow
def test_every_condition_runs_and_the_optimiser_removes_exact_penetrations(tmp_path):
    config = BenchConfig(
        train=5, test=2, seed=3, world="gap", physics_tune_pushes=2, physics_tune_evals=4,
        optimizer_grid=(25.0,),
        kde=KDEConfig(block_steps=(2.0,), velocity_windows=(4,), **SMALL_KDE),
        kde_paper=KDEConfig.paper(**SMALL_KDE),
    )  # fmt: skip
    result = run_job("polyflap", config, tmp_path, log=lambda _: None)
    json.dumps(to_jsonable(result))  # the job result is JSON-ready
    conditions = result["conditions"]
    assert set(conditions) == set(CONDITIONS)
    for name, c in conditions.items():
        assert np.isfinite([c[k] for k in ("err_track", "err_true", "pos_mm", "adds_mm")]).all()
        low, high = c["err_true_ci"]
        assert low <= c["err_true_median"] <= high, name
        assert c["seconds_per_sim_second"] > 0
    # penetrations are exact (MuJoCo geom distances), not the optimiser's own points
    assert conditions["kde_opt"]["penetration_finger_mm"] <= conditions["kde"][
        "penetration_finger_mm"] + 0.5  # fmt: skip
    assert conditions["kde_clean_opt"]["penetration_mm"] < 1.0
    assert conditions["kde_opt"]["corrections"]["frames"] > 0
    assert result["cleaning_effect"]["frames"] > 0
    assert result["optimizer_choice"]["c_quaternion"] == 25.0
    assert "kde_vs_kde_clean_opt" in result["comparisons"]
    # the constant reference never moves; the oracle starts from the true poses
    assert conditions["constant"]["pos_mm"] > 0.0
    # the datasets are kept and reused by the next run
    assert list(tmp_path.glob("gap_default_d0/push_polyflap.h5"))


def test_hidden_physics_is_fixed_per_object_seed_and_draw_and_not_the_default():
    a, b = hidden_physics("cylinder", 0), hidden_physics("cylinder", 0)
    assert a == b
    assert a != hidden_physics("cylinder", 1)
    assert a != hidden_physics("cylinder", 0, draw=1)
    assert a["mass"] != pytest.approx(0.2)


def test_correction_effect_measures_error_against_the_truth_before_and_after():
    truth = np.tile([1.0, 0, 0, 0, 0.0, 0.0, 0.4], (5, 1))
    worse = truth[2] + np.array([0, 0, 0, 0, 0.01, 0, 0])
    better = truth[2] + np.array([0, 0, 0, 0, 0.002, 0, 0])
    effect = correction_effect([[(2, worse, better)]], [truth])
    assert effect["frames"] == 1
    assert effect["l1_share_improved"] == 1.0
    assert effect["pos_mm_change_median"] == pytest.approx(-8.0)
    assert correction_effect([[]], [truth]) == {"frames": 0}


def test_bench_config_rejects_unknown_conditions_and_presets():
    with pytest.raises(ValueError, match="unknown conditions"):
        BenchConfig(conditions=("kde", "oracle_physics"))
    with pytest.raises(ValueError, match="tracker preset"):
        dataclasses.replace(BenchConfig(), tracker="perfect")


def test_cli_runs_both_worlds_and_writes_the_documented_json(tmp_path, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import bench_push

    report = bench_push.main([
        "--objects", "polyflap", "--train", "5", "--test", "2", "--workers", "1",
        "--conditions", "constant", "constant_velocity", "physics_default",
        "--out", str(tmp_path), "--json", str(tmp_path / "out.json"),
    ])  # fmt: skip
    saved = json.loads((tmp_path / "out.json").read_text())
    assert saved["protocol"] == "paper" and saved["tracker"] == "default"
    for world in ("matched", "gap"):
        conditions = saved["worlds"][world]["objects"]["polyflap"]["conditions"]
        assert set(conditions) == {"constant", "constant_velocity", "physics_default"}
        for c in conditions.values():
            low, high = c["err_true_ci"]
            assert low <= c["err_true_median"] <= high
    assert report["goals"] and "## Goals" in capsys.readouterr().out
    assert (tmp_path / "full" / "seed0" / "errors_gap.png").exists()
