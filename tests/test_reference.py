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
