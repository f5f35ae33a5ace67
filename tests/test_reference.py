"""The trivial reference predictors behave as their names say."""

from __future__ import annotations

import numpy as np
import pytest

from kopt_gym.dataset import Trajectory
from kopt_gym.errors import NotFittedError
from predictors.reference import ConstantPredictor, ConstantVelocityPredictor

START = np.array([[1.0, 0, 0, 0, 0.0, 0.0, 0.45], [1.0, 0, 0, 0, 0.001, 0.0, 0.45]])
FINGER = np.tile([1.0, 0, 0, 0, 0.1, 0.0, 0.42], (10, 1))


def _push() -> Trajectory:
    poses = np.tile(START[0], (4, 1))
    return Trajectory(FINGER[:4], poses, poses, np.zeros(4, bool), "polyflap")


def test_constant_stays_and_constant_velocity_keeps_moving(tmp_path):
    constant = ConstantPredictor().fit([_push()])
    out = constant.rollout(START, FINGER)
    np.testing.assert_allclose(out[2:], np.tile(START[1], (8, 1)))
    velocity = ConstantVelocityPredictor().fit([_push()])
    out = velocity.rollout(START, FINGER)
    np.testing.assert_allclose(out[:, 4], 0.001 * np.arange(10), atol=1e-12)
    loaded = ConstantVelocityPredictor.load(velocity.save(tmp_path / "cv.npz"))
    np.testing.assert_allclose(loaded.rollout(START, FINGER), out)


def test_references_need_fit_like_every_predictor():
    with pytest.raises(NotFittedError, match="fit"):
        ConstantPredictor().rollout(START, FINGER)


def test_rollout_errors_score_each_trajectory_against_the_chosen_poses():
    """One eq. (10) error per trajectory, from its tracked frames 0-1: a resting object costs
    a constant predictor nothing on its true poses and the tracker's offset on its tracked
    ones; an unknown reference is refused."""
    from kopt_gym.errors import InvalidArgumentError
    from kopt_gym.metrics import pose_l1_error

    rest = np.tile(START[0], (6, 1))
    tracked = rest.copy()
    tracked[2:, 4] += 0.002  # the tracker drifts 2 mm after frame 1
    trajs = [Trajectory(FINGER[:6], rest, rest, np.zeros(6, bool), "polyflap"),
             Trajectory(FINGER[:6], rest, tracked, np.zeros(6, bool), "polyflap")]  # fmt: skip
    constant = ConstantPredictor().fit(trajs)
    true_errors = constant.rollout_errors(trajs, "true")
    np.testing.assert_allclose(true_errors, 0.0, atol=1e-12)
    tracked_errors = constant.rollout_errors(trajs, "tracked")
    assert tracked_errors[0] == pytest.approx(0.0, abs=1e-12)
    assert tracked_errors[1] > 0
    assert tracked_errors[1] == pytest.approx(pose_l1_error(tracked, rest))
    with pytest.raises(InvalidArgumentError, match="reference"):
        constant.rollout_errors(trajs, "predicted")
