"""Held-out evaluation of in-hand estimators: dropped episodes count up to their drop, diverged
estimates count as infinite, and the benchmark's jobs run end to end on a small pair file."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_mlp import synthetic_pairs

from baselines.hand_regressors import ConstantPose
from kopt_gym import metrics
from kopt_gym.envs.shadow_hand.pairs import PairDataset, PairMetadata, PairWriter
from predictors import hand_benchmark as hb
from predictors.hand_evaluation import (
    batched_cost,
    error_curve,
    held_out_episodes,
    horizon_errors,
    latency,
    paired_test,
    track_episodes,
)

torch.set_num_threads(1)
POINTS = np.random.default_rng(0).normal(size=(30, 3)) * 0.02


@pytest.fixture(scope="module")
def pair_file(tmp_path_factory):
    """12 episodes of 30 steps, 4 of them cut short (the object 'dropped') at 10-20 steps."""
    path = tmp_path_factory.mktemp("eval") / "pairs_egg.h5"
    data = synthetic_pairs(n_episodes=12, steps=30, seed=5)
    with PairWriter(path, PairMetadata("synthetic", seed=0), chunk_rows=128) as w:
        for e in range(12):
            sel = np.flatnonzero(data["episode"] == e)
            if e % 3 == 0:
                sel = sel[: 10 + e]  # dropped
            w.append(**{k: v[sel] for k, v in data.items()})
            w.end_episode()
    return path


def test_dropped_episodes_are_kept_and_counted_up_to_their_drop(pair_file):
    with PairDataset.open(pair_file) as ds:
        episodes = held_out_episodes(ds, np.arange(len(ds)), steps=25, limit=12)
    assert len(episodes) == 12 and episodes.dropped == 4
    np.testing.assert_array_equal(episodes.lengths[::3], [10, 13, 16, 19])
    assert np.isnan(episodes.poses[0, 11:]).all() and np.isfinite(episodes.poses[0, :11]).all()
    open_loop, forced = track_episodes(ConstantPose(), episodes)
    np.testing.assert_array_equal(open_loop[:, 5], episodes.poses[:, 0])  # never moves
    errors = horizon_errors(episodes, open_loop, POINTS, (0, 0, 1), horizons=(1, 10, 15, 25))
    assert [errors["pos_mm"][t]["n"] for t in ("1", "10", "15", "25")] == [12, 12, 10, 8]
    alive = episodes.lengths >= 15
    want = metrics.position_error_mm(episodes.poses[alive, 15], open_loop[alive, 15])
    assert errors["pos_mm"]["15"]["median"] == pytest.approx(
        np.percentile(want, 50, method="nearest")
    )
    assert errors["rot_sym_deg"]["25"]["median"] <= errors["rot_deg"]["25"]["median"]
    lo, hi = errors["pos_mm"]["25"]["ci"]
    assert lo <= errors["pos_mm"]["25"]["median"] <= hi
    curve = error_curve(episodes, open_loop)
    assert len(curve) == 26 and curve[0] == 0.0 and np.isfinite(curve).all()


def test_a_diverged_estimate_counts_as_infinite(pair_file):
    with PairDataset.open(pair_file) as ds:
        episodes = held_out_episodes(ds, np.arange(len(ds)), steps=25, limit=12)
    pred = np.repeat(episodes.poses[:, :1], 26, axis=1)
    pred[1, 20:] = np.nan  # diverged at step 20
    errors = horizon_errors(episodes, pred, POINTS, None, horizons=(25,))
    assert errors["pos_mm"]["25"]["diverged"] == 1
    assert np.isinf(errors["pos_mm"]["25"]["values"]).sum() == 1
    test = paired_test(errors["pos_mm"]["25"]["values"], [0.0] * 8)
    assert test["p"] < 0.05 and test["median_diff"] > 0


def test_latency_and_batched_cost_are_measured(pair_file):
    with PairDataset.open(pair_file) as ds:
        episodes = held_out_episodes(ds, np.arange(len(ds)), steps=25, limit=12)
    lat = latency(ConstantPose(), episodes, repeats=2, calls=50)
    assert 0 < lat["iqr"][0] <= lat["median"] <= lat["iqr"][1] and len(lat["run_medians"]) == 2
    cost = batched_cost(ConstantPose(), episodes, batches=(1, 8), steps=5)  # B=1: batched path
    assert set(cost) == {"1", "8"} and all(v > 0 for v in cost.values())


@pytest.mark.slow
def test_benchmark_jobs_train_fit_and_evaluate_on_the_same_rows(pair_file, tmp_path):
    settings = hb.Settings(pairs={"egg": 1}, iterations=20, early=10, episodes=5, sizes=(),
                           scaling_pairs=0)  # fmt: skip
    jobs = hb.jobs(settings, {"egg": pair_file}, tmp_path, seed=0)
    report = [j for j in jobs if j.get("name") == "mlp_report"][0]
    baselines = [j for j in jobs if j["kind"] == "baselines"][0]
    report["model"] = {"hidden": (16,)}
    for job in (report, baselines):
        result = hb.run_job(job)
        assert result["episodes"] == 1  # 10 % of the 12 episodes are held out
        for name, r in result["models"].items():
            assert set(r) >= {"pos_mm", "rot_deg", "rot_sym_deg", "adds_mm", "one_step"}, name
            assert r["pos_mm"]["1"]["n"] == 1
    assert set(result["models"]) == set(hb.BASELINES)
    cached = json.loads((tmp_path / "egg" / "baselines" / "result.json").read_text())
    assert hb.run_job(baselines)["models"].keys() == cached["models"].keys()  # from the cache
    assert (tmp_path / "egg" / "mlp_report" / "ckpt_iter10.pt").is_file()  # the early model
