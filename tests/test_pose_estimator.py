"""The in-hand estimator interface: every estimator fits, tracks, saves and loads the same way,
so one can be swapped for another; HandReading checks; the hand observer wrapper."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from test_mlp import synthetic_pairs

import kopt_gym  # noqa: F401
from baselines.hand_regressors import (
    ConstantPose,
    LinearRegression,
    PolynomialRegression,
    RigidGrasp,
)
from kopt_gym.envs.shadow_hand.observer import HandTrackingObserver
from kopt_gym.errors import CheckpointError, InvalidArgumentError, NotFittedError
from predictors.frame_regressor import FrameRegressor
from predictors.mlp import MLPPredictor
from predictors.pose_estimator import HandReading, InHandEstimator, load_estimator

torch.set_num_threads(1)

ESTIMATORS = {
    "constant": lambda: ConstantPose(),
    "rigid_grasp": lambda: RigidGrasp(),
    "linear": lambda: LinearRegression(extras=("velocities",)),
    "poly2": lambda: PolynomialRegression(2, inputs="world", update="se3"),
    "mlp": lambda: MLPPredictor(
        inputs="palm",
        update="rotvec",
        extras=("targets",),
        hidden=(32,),
        iterations=30,
        device="cpu",
    ),  # fmt: skip
    "frame_regressor": lambda: FrameRegressor(hidden=(16,), iterations=30),
}


@pytest.fixture(scope="module")
def data():
    return synthetic_pairs(n_episodes=12, steps=30, seed=3)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_every_estimator_fits_tracks_saves_and_loads_alike(name, data, tmp_path):
    estimator = ESTIMATORS[name]().fit(data)
    assert isinstance(estimator, InHandEstimator) and estimator.is_fitted
    episode = data["episode"] == 0
    hands = HandReading(
        np.vstack([data["joints_prev"][episode][:1], data["joints"][episode]]),
        np.vstack([data["velocities_prev"][episode][:1], data["velocities"][episode]]),
        np.vstack([data["targets"][episode][:1], data["targets"][episode]]),
    )
    start = data["object_prev"][episode][0]
    track = estimator.track(start, hands)
    assert track.shape == (31, 7) and np.isfinite(track).all()
    np.testing.assert_allclose(np.linalg.norm(track[:, :4], axis=1), 1.0, atol=1e-9)
    path = estimator.save(tmp_path / ("model.pt" if name == "mlp" else "model.npz"))
    loaded = load_estimator(path)
    assert type(loaded) is type(estimator)
    np.testing.assert_allclose(loaded.track(start, hands), track, atol=1e-12)
    # many hands at once: the same as one at a time, up to the float32 networks' rounding
    many = loaded.track(np.stack([start] * 2), hands.map(lambda a: np.stack([a] * 2)))
    np.testing.assert_allclose(many[1], track, atol=1e-6)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_a_correction_is_where_the_next_open_loop_step_starts(name, data):
    """``correct`` (an observer's fix of the estimate, as the fused estimator's) replaces the
    previous pose of the next step, on the batch-1 path as on the batched one."""
    estimator = ESTIMATORS[name]().fit(data)
    rows = np.flatnonzero(data["episode"] == 1)[:3]
    hands = [HandReading(data["joints"][r], data["velocities"][r], data["targets"][r])
             for r in rows]  # fmt: skip
    fixed = data["object"][rows[2]]  # a pose other than the track's own
    for single in (True, False):
        wrap = (lambda a: a) if single else (lambda a: a[None])
        estimator.reset(wrap(data["object_prev"][rows[0]]), hands[0].map(wrap))
        estimator.predict(hands[1].map(wrap))
        estimator.correct(wrap(fixed))
        step = estimator.predict(hands[2].map(wrap))
        expected = estimator.predict_batch(hands[1].map(lambda a: a[None]),
                                           hands[2].map(lambda a: a[None]),
                                           fixed[None])[0]  # fmt: skip
        np.testing.assert_allclose(step if single else step[0], expected, atol=1e-9)
    with pytest.raises(InvalidArgumentError, match=r"shape \(7,\); pass \(1, 7\)"):
        estimator.correct(fixed)  # reset with (1, 7) poses: corrections are (1, 7) too


def test_hand_readings_say_what_is_missing():
    reading = HandReading(np.zeros(24))
    with pytest.raises(InvalidArgumentError, match="reads velocities"):
        reading.check(("velocities",))
    with pytest.raises(InvalidArgumentError, match=r"expected \(3, 24\)"):
        HandReading(np.zeros((2, 24))).check((), (3,))
    info = {"joint_angles": np.ones(24), "joint_velocities": np.zeros(24),
            "actuator_targets": np.zeros(20)}  # fmt: skip
    assert HandReading.coerce(info).targets.shape == (20,)
    with pytest.raises(InvalidArgumentError, match="side"):
        HandReading.from_pairs({}, "later")


def test_tracking_needs_a_reset_and_a_fitted_model(data, tmp_path):
    with pytest.raises(NotFittedError):
        LinearRegression().reset(np.eye(1, 7)[0], np.zeros(24))
    constant = ConstantPose()
    with pytest.raises(InvalidArgumentError, match="reset"):
        RigidGrasp().predict(np.zeros(24))
    with pytest.raises(InvalidArgumentError, match="reset"):
        constant.correct(np.eye(1, 7)[0])
    with pytest.raises(InvalidArgumentError, match="object_pose"):
        constant.reset(np.zeros(6), np.zeros(24))
    with pytest.raises(CheckpointError, match="not found"):
        load_estimator(tmp_path / "none.npz")
    kde_like = tmp_path / "other.npz"
    from predictors.checkpoint import save_checkpoint

    save_checkpoint(kde_like, "kde", 1, {}, {})
    with pytest.raises(CheckpointError, match="not an in-hand estimator"):
        load_estimator(kde_like)


def test_the_observer_feeds_the_hand_info_and_stores_the_estimate():
    env = gym.make("kopt_gym/ShadowHandTrack-v0")
    observer = HandTrackingObserver(env, RigidGrasp(), ghost=False)
    _, info = observer.reset(seed=0)
    np.testing.assert_array_equal(info["predicted_object_pose"], info["object_pose"])
    rigid = RigidGrasp()
    expected = info["object_pose"]
    prev = HandReading.from_info(info)
    for _ in range(3):
        _, _, _, _, info = observer.step(np.full(20, 0.3, np.float32))
        cur = HandReading.from_info(info)
        expected = rigid.predict_batch(prev.take(None), cur.take(None), expected[None])[0]
        prev = cur
    np.testing.assert_allclose(info["predicted_object_pose"], expected, atol=1e-12)
    np.testing.assert_allclose(observer.predicted_object_pose, expected, atol=1e-12)
