"""The simulated person's motions: smooth, bounded, reproducible, the paper's tracks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kopt_gym.envs.handover.motions import MOTIONS, MotionParams, min_jerk, object_path
from kopt_gym.errors import InvalidArgumentError

DT = 1 / 120


def _rates(path: np.ndarray):
    """Speed (m/s), acceleration (m/s^2) and angular speed (rad/s) by finite differences."""
    velocity = np.diff(path[:, 4:], axis=0) / DT
    acceleration = np.diff(velocity, axis=0) / DT
    rot = Rotation.from_quat(path[:, :4], scalar_first=True)
    angular = (rot[:-1].inv() * rot[1:]).magnitude() / DT
    return (np.linalg.norm(velocity, axis=1), np.linalg.norm(acceleration, axis=1), angular)


@pytest.mark.parametrize("motion", MOTIONS)
def test_paths_are_smooth_bounded_and_reproducible(motion):
    params = MotionParams(speed=0.1, angular_speed=0.6)
    path = object_path(motion, params, 30.0, DT, np.random.default_rng(4))
    assert path.shape == (3601, 7)
    np.testing.assert_allclose(np.linalg.norm(path[:, :4], axis=1), 1.0, atol=1e-12)
    speed, acceleration, angular = _rates(path)
    assert speed.max() <= params.speed * 1.01
    assert angular.max() <= params.angular_speed * 1.01
    assert acceleration.max() < 1.0  # m/s^2: no jumps (a 1 mm step would be 14 m/s^2 here)
    assert np.abs(np.diff(acceleration)).max() < 0.1  # and no acceleration jumps either
    assert speed.max() > 0.05 or angular.max() > 0.3  # it does move
    again = object_path(motion, params, 30.0, DT, np.random.default_rng(4))
    np.testing.assert_array_equal(path, again)
    other = object_path(motion, params, 30.0, DT, np.random.default_rng(5))
    assert not np.array_equal(path, other)


def test_random_motion_stays_in_the_workspace_with_bounded_tilt():
    params = MotionParams(speed=0.2)
    low, high = np.array(params.workspace_low), np.array(params.workspace_high)
    for seed in range(5):
        path = object_path("random", params, 30.0, DT, np.random.default_rng(seed))
        assert np.all(path[:, 4:] >= low - 1e-12) and np.all(path[:, 4:] <= high + 1e-12)
        up = Rotation.from_quat(path[:, :4], scalar_first=True).apply([0, 0, 1])
        assert np.degrees(np.arccos(up[:, 2].clip(-1, 1))).max() <= 20.0 + 1e-6


def test_track_translate_goes_30_cm_forward_and_back_along_a_line():
    path = object_path("track_translate", MotionParams(speed=0.1), 30.0, DT,
                       np.random.default_rng(0))  # fmt: skip
    y = path[:, 5]
    assert y.max() - y.min() == pytest.approx(0.30, abs=1e-6)
    assert np.ptp(path[:, 4]) == 0 and np.ptp(path[:, 6]) == 0  # a straight line
    assert np.ptp(path[:, :4], axis=0).max() == 0  # no rotation
    # it comes back: the far end is reached and left again
    far = np.flatnonzero(np.isclose(y, y.max(), atol=1e-4))
    back = np.flatnonzero(np.isclose(y, y.min(), atol=1e-4))
    assert far.size and back.max() > far.min()


def test_track_rotate_turns_about_a_vertical_line_through_the_object():
    params = MotionParams(angular_speed=0.5)
    path = object_path("track_rotate", params, 30.0, DT, np.random.default_rng(0))
    assert np.ptp(path[:, 4:], axis=0).max() == 0  # the centre stays put
    rot = Rotation.from_quat(path[:, :4], scalar_first=True)
    np.testing.assert_allclose(rot.apply([0, 0, 1]), np.tile([0, 0, 1], (len(path), 1)), atol=1e-12)
    yaw = np.unwrap(rot.as_euler("xyz")[:, 2])
    assert np.ptp(yaw) == pytest.approx(2 * params.rotate_amplitude, abs=1e-6)


def test_akinola_motions_keep_their_speed_after_the_ramp():
    for motion in ("linear", "sinusoid", "circular"):
        path = object_path(motion, MotionParams(speed=0.04), 30.0, DT, np.random.default_rng(0))
        speed, _, _ = _rates(path)
        assert np.ptp(path[:, 6]) == 0  # a horizontal plane
        cruising = speed[int(2.0 / DT) : int(4.0 / DT)]
        assert np.allclose(cruising, 0.04, atol=2e-3), motion
    circle = object_path("circular", MotionParams(), 30.0, DT, np.random.default_rng(0))
    radius = np.linalg.norm(circle[:, 4:6] - circle[:, 4:6].mean(axis=0), axis=1)
    assert np.allclose(radius, 0.12, atol=2e-3)


def test_min_jerk_scaling():
    tau = np.linspace(0, 1, 1001)
    s = min_jerk(tau)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    assert np.diff(s).max() * 1000 == pytest.approx(1.875, abs=1e-3)


def test_bad_input_names_the_valid_values():
    with pytest.raises(InvalidArgumentError, match="valid motions: random, track_translate"):
        object_path("spiral", MotionParams(), 1.0, DT, np.random.default_rng(0))
    with pytest.raises(InvalidArgumentError, match="speed"):
        MotionParams(speed=-0.1)
    with pytest.raises(InvalidArgumentError, match="workspace_low"):
        MotionParams(workspace_low=(1.0, 0.0, 0.0), workspace_high=(0.5, 1.0, 1.0))
    with pytest.raises(InvalidArgumentError, match="must be > 0"):
        MotionParams(ramp_time=0.0)
    assert math.isfinite(MotionParams().max_tilt)
