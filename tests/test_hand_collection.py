"""Hand pair collection and the tracking baselines."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import kopt_gym  # noqa: F401
from baselines.hand_regressors import (
    ConstantPose,
    LinearRegression,
    PolynomialRegression,
    RigidGrasp,
)
from kopt_gym import geometry
from kopt_gym.errors import InvalidArgumentError, NotFittedError
from kopt_gym.hand_collection import collect_hand_pairs
from kopt_gym.hand_pairs import PairDataset


def test_collected_pairs_are_consecutive_steps_and_the_same_on_two_workers(tmp_path):
    one = collect_hand_pairs(tmp_path / "one.h5", pairs=250, episode_steps=60, seed=4,
                             workers=1, progress=False)  # fmt: skip
    collect_hand_pairs(tmp_path / "two.h5", pairs=250, episode_steps=60, seed=4,
                             workers=2, progress=False)  # fmt: skip
    assert one["pairs"] >= 250 and one["pairs_per_s"] > 0
    with PairDataset.open(tmp_path / "one.h5") as a, PairDataset.open(tmp_path / "two.h5") as b:
        ra, rb = a.read(), b.read()
        for key in ("joints", "object", "episode", "step"):
            np.testing.assert_array_equal(ra[key], rb[key])
        # within an episode, each pair's "previous" is the previous pair's "next"
        same = ra["episode"][1:] == ra["episode"][:-1]
        np.testing.assert_allclose(ra["joints_prev"][1:][same], ra["joints"][:-1][same], atol=1e-6)
        np.testing.assert_array_equal(ra["object_prev"][1:][same], ra["object"][:-1][same])


def _hand_pairs(n: int = 400, seed: int = 0):
    """Joint pairs from the env and an object glued to the palm (a rigid grasp)."""
    env = gym.make("kopt_gym/ShadowHandTrack-v0")
    rng = np.random.default_rng(seed)
    low, high = env.unwrapped.model.jnt_range[:24].T
    joints_prev = rng.uniform(low, high, (n, 24)) * 0.5 + (low + high) / 4
    joints = np.clip(joints_prev + rng.normal(0, 0.02, (n, 24)), low, high)
    rigid = RigidGrasp(env.unwrapped.model)
    offset = np.array([0.96, 0.1, -0.2, 0.15, 0.01, -0.02, 0.05])
    offset[:4] /= np.linalg.norm(offset[:4])
    object_prev = geometry.compose(rigid.palm_poses(joints_prev), offset)
    obj = geometry.compose(rigid.palm_poses(joints), offset)
    pairs = {"joints_prev": joints_prev, "joints": joints, "object_prev": object_prev,
             "object": obj}  # fmt: skip
    return env, pairs


def test_rigid_grasp_reproduces_an_object_glued_to_the_palm():
    env, pairs = _hand_pairs()
    model = RigidGrasp(env.unwrapped.model).fit(pairs)
    pred = model.predict_batch(pairs["joints_prev"], pairs["joints"], pairs["object_prev"])
    np.testing.assert_allclose(geometry.position_error(pred, pairs["object"]), 0, atol=1e-9)
    moved = geometry.position_error(pairs["object_prev"], pairs["object"])
    assert moved.mean() > 1e-3  # the palm did move the object


def test_regressors_beat_the_constant_pose_on_held_out_pairs():
    _, pairs = _hand_pairs(n=2000, seed=1)
    train = {k: v[:1500] for k, v in pairs.items()}
    test = {k: v[1500:] for k, v in pairs.items()}
    args = (test["joints_prev"], test["joints"], test["object_prev"])

    def error(model):
        return geometry.position_error(model.fit(train).predict_batch(*args), test["object"]).mean()

    constant = error(ConstantPose())
    assert error(LinearRegression()) < 0.5 * constant
    assert error(PolynomialRegression(3)) < 0.5 * constant


def test_baseline_errors_are_clear():
    with pytest.raises(NotFittedError, match="fit"):
        LinearRegression().predict_batch(np.zeros((1, 24)), np.zeros((1, 24)), np.eye(1, 7))
    with pytest.raises(InvalidArgumentError, match="degree"):
        PolynomialRegression(7)
    with pytest.raises(InvalidArgumentError, match="joints_prev"):
        ConstantPose().predict_batch(np.zeros((1, 20)), np.zeros((1, 24)), np.eye(1, 7))
