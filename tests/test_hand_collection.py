"""Hand pair collection (local pool and Ray, with a killed worker) and the tracking baselines."""

from __future__ import annotations

import os
import signal

import gymnasium as gym
import numpy as np
import pytest

import kopt_gym  # noqa: F401
from baselines.hand_regressors import (
    ConstantPose,
    LinearRegression,
    PolynomialRegression,
    RigidGrasp,
    fit_regressions,
    n_terms,
)
from kopt_gym import geometry
from kopt_gym.envs.shadow_hand.collection import collect_hand_pairs
from kopt_gym.envs.shadow_hand.pairs import PairDataset, partial_path
from kopt_gym.errors import InvalidArgumentError, NotFittedError
from predictors.hand_encoding import Encoding
from predictors.pose_estimator import HandReading


def _same_files(a_path, b_path) -> None:
    with PairDataset.open(a_path) as a, PairDataset.open(b_path) as b:
        assert a.fields == b.fields
        ra, rb = a.read(), b.read()
        for key in a.fields:
            np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)


def test_collected_pairs_are_consecutive_steps_and_the_same_on_two_workers(tmp_path):
    one = collect_hand_pairs(tmp_path / "one.h5", pairs=250, episode_steps=60, seed=4,
                             workers=1, progress=False)  # fmt: skip
    collect_hand_pairs(tmp_path / "two.h5", pairs=250, episode_steps=60, seed=4,
                       workers=2, progress=False)  # fmt: skip
    assert one["pairs"] >= 250 and one["pairs_per_s"] > 0 and one["backend"] == "local"
    _same_files(tmp_path / "one.h5", tmp_path / "two.h5")
    with PairDataset.open(tmp_path / "one.h5") as a:
        ra = a.read()
        assert a.has_extras
        # within an episode, each pair's "previous" is the previous pair's "next"
        same = ra["episode"][1:] == ra["episode"][:-1]
        for prev, nxt in (("joints_prev", "joints"), ("velocities_prev", "velocities")):
            np.testing.assert_allclose(ra[prev][1:][same], ra[nxt][:-1][same], atol=1e-6)
        np.testing.assert_array_equal(ra["object_prev"][1:][same], ra["object"][:-1][same])
        assert np.abs(ra["velocities"]).max() > 0.1  # rad/s: the joints really move
        # the actuator targets approach the joints they drive (position servos)
        assert np.abs(ra["targets"][:, :2] - ra["joints"][:, :2]).mean() < 0.2


def test_a_touch_collection_holds_the_same_episodes_and_their_touch(tmp_path):
    kwargs = dict(pairs=120, episode_steps=40, seed=4, workers=1, progress=False)
    collect_hand_pairs(tmp_path / "plain.h5", **kwargs)
    collect_hand_pairs(tmp_path / "touch.h5", touch_sensors=True, **kwargs)
    with PairDataset.open(tmp_path / "plain.h5") as a, PairDataset.open(tmp_path / "touch.h5") as b:
        assert not a.has_touch and b.has_touch and b.fields == (*a.fields, "touch")
        ra, rb = a.read(), b.read()
        for key in a.fields:
            np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)
        assert rb["touch"].shape == (len(rb["joints"]), 97) and (rb["touch"] >= 0).all()
        assert (rb["touch"] > 0).any(1).mean() > 0.9  # the egg touches the hand in most steps
        assert b.metadata.env_kwargs["touch_sensors"] is True


@pytest.mark.slow
def test_ray_collection_survives_a_killed_worker_without_loss_or_duplicates(tmp_path):
    pytest.importorskip("ray")
    kwargs = dict(pairs=900, episode_steps=40, seed=7, progress=False)
    collect_hand_pairs(tmp_path / "local.h5", workers=1, **kwargs)
    killed: list[int] = []

    def kill_one(progress) -> None:
        if not killed and progress.pairs > 200:
            pid = progress.worker_pids()[0]
            os.kill(pid, signal.SIGKILL)  # mid-task: the actor holds queued episodes
            killed.append(pid)

    summary = collect_hand_pairs(tmp_path / "ray.h5", workers=2, backend="ray",
                                 episodes_per_task=2, callback=kill_one, **kwargs)  # fmt: skip
    assert killed and summary["restarts"] == 1 and summary["backend"] == "ray"
    _same_files(tmp_path / "local.h5", tmp_path / "ray.h5")  # nothing lost, nothing twice
    with PairDataset.open(tmp_path / "ray.h5") as ds:
        np.testing.assert_array_equal(ds.episodes, np.arange(len(ds.episodes)))


@pytest.mark.parametrize("resume_on", ["local", pytest.param("ray", marks=pytest.mark.slow)])
def test_an_interrupted_collection_resumes_to_the_uninterrupted_file(tmp_path, resume_on):
    """Stopped mid-run (Ctrl-C), the partial file is resumed, also on the other backend."""
    if resume_on == "ray":
        pytest.importorskip("ray")
    kwargs = dict(pairs=300, episode_steps=30, seed=3, progress=False)
    collect_hand_pairs(tmp_path / "whole.h5", workers=1, **kwargs)

    def stop(progress) -> None:
        if progress.pairs > 100:
            raise KeyboardInterrupt

    path = tmp_path / "resumed.h5"
    with pytest.raises(KeyboardInterrupt):
        collect_hand_pairs(path, workers=1, callback=stop, **kwargs)
    assert not path.exists() and partial_path(path).is_file()
    summary = collect_hand_pairs(path, workers=2, backend=resume_on, **kwargs)
    assert 0 < summary["new_pairs"] < summary["pairs"]  # only the missing episodes were run
    assert not partial_path(path).exists()
    _same_files(tmp_path / "whole.h5", path)


def test_bad_collection_options():
    with pytest.raises(InvalidArgumentError, match="backend"):
        collect_hand_pairs("x.h5", pairs=10, backend="spark")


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


def _motion_pairs(n: int, seed: int) -> dict[str, np.ndarray]:
    """Pairs whose world motion is a smooth function of the joint change (fingers pushing)."""
    rng = np.random.default_rng(seed)
    joints_prev = rng.uniform(-0.5, 0.5, (n, 24))
    joints = joints_prev + rng.normal(0, 0.05, (n, 24))
    a, b = np.random.default_rng(99).normal(size=(2, 24, 3))
    object_prev = geometry.make_pose([1.0, 0, 0, 0], rng.normal(0, 0.01, (n, 3)) + [1, 0.9, 0.2])
    obj = object_prev.copy()
    change = joints - joints_prev
    obj[:, 4:] += 0.01 * (change @ a) + 0.05 * (change @ b) ** 2
    return {"joints_prev": joints_prev, "joints": joints, "object_prev": object_prev,
            "object": obj}  # fmt: skip


def test_regressors_beat_the_constant_pose_on_held_out_pairs():
    data = _motion_pairs(7000, seed=1)
    train = {k: v[:6000] for k, v in data.items()}
    test = {k: v[6000:] for k, v in data.items()}
    args = (test["joints_prev"], test["joints"], test["object_prev"])

    def error(model):
        return geometry.position_error(model.fit(train).predict_batch(*args), test["object"]).mean()

    constant = error(ConstantPose())
    linear = error(LinearRegression(inputs="world", update="add"))
    poly = error(PolynomialRegression(3, inputs="world", update="add"))
    assert linear < 0.9 * constant
    assert poly < 0.1 * linear  # the quadratic part of the motion needs the pairwise terms


def test_one_pass_fits_every_degree_as_separate_fits_would():
    data = _motion_pairs(3000, seed=2)
    enc = Encoding("world", "add")
    together = fit_regressions(data, None, (1, 2, 3), enc, ridge=1e-2)
    alone = PolynomialRegression(2, "world", "add", ridge=1e-2).fit(data)
    np.testing.assert_allclose(together[2].weights, alone.weights, rtol=1e-3, atol=1e-9)
    # the same term structure at every degree: the pairwise products are in from degree 2
    assert together[1].weights.shape[0] == 1 + 55
    assert together[3].weights.shape[0] == 1 + n_terms(55, 3) == 1 + 3 * 55 + 55 * 54 // 2


def test_baseline_errors_are_clear():
    with pytest.raises(NotFittedError, match="fit"):
        LinearRegression().predict_batch(np.zeros((1, 24)), np.zeros((1, 24)), np.eye(1, 7))
    with pytest.raises(InvalidArgumentError, match="degree"):
        PolynomialRegression(7)
    with pytest.raises(InvalidArgumentError, match="joints"):
        ConstantPose().predict_batch(np.zeros((1, 20)), np.zeros((1, 24)), np.eye(1, 7))
    with pytest.raises(InvalidArgumentError, match="velocities"):
        LinearRegression(extras=("velocities",)).fit(_motion_pairs(50, 0))
    reading = HandReading(np.zeros((1, 24)))
    with pytest.raises(InvalidArgumentError, match="object_prev"):
        ConstantPose().predict_batch(reading, reading, np.zeros((1, 6)))
