"""The simulated tracker's error structure: jitter, slow bias, jumps, seeding."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kopt_gym.errors import InvalidArgumentError
from kopt_gym.geometry import rotation_error
from kopt_gym.tracker import SimulatedTracker, TrackerNoise

DT = 1 / 30
POSE = np.array([0.8, 0.0, 0.6, 0.0, 0.05, -0.02, 0.45])  # unit quaternion, on the table


def track(noise: TrackerNoise, frames: int, seed: int = 0) -> np.ndarray:
    tracker = SimulatedTracker(noise, DT)
    tracker.reset(np.random.default_rng(seed))
    return np.stack([tracker.observe(POSE) for _ in range(frames)])  # (frames, 7)


def test_noiseless_tracker_reports_the_true_pose():
    np.testing.assert_allclose(track(TrackerNoise.noiseless(), 50), np.tile(POSE, (50, 1)))


def test_same_seed_same_track_and_unit_quaternions():
    a, b = track(TrackerNoise(), 600, seed=4), track(TrackerNoise(), 600, seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, track(TrackerNoise(), 600, seed=5))
    np.testing.assert_allclose(np.linalg.norm(a[:, :4], axis=1), 1.0, atol=1e-12)


def test_depth_error_exceeds_lateral_error():
    noise = dataclasses.replace(TrackerNoise.noiseless(), lateral_jitter_std=0.001,
                                depth_jitter_std=0.004)  # fmt: skip
    error = track(noise, 6000)[:, 4:] - POSE[4:]
    axis = np.subtract(noise.camera_target, noise.camera_position)
    axis /= np.linalg.norm(axis)
    along = error @ axis
    across = error - np.outer(along, axis)
    assert along.std() == pytest.approx(0.004, rel=0.05)
    assert np.sqrt((across**2).sum(1).mean() / 2) == pytest.approx(0.001, rel=0.05)


def test_bias_is_slowly_varying_with_the_stated_time_constant():
    noise = dataclasses.replace(TrackerNoise.noiseless(), bias_position_std=0.003,
                                bias_time_constant=1.0)  # fmt: skip
    x = np.concatenate([track(noise, 3000, seed=s)[:, 4] - POSE[4] for s in range(4)])
    assert x.std() == pytest.approx(0.003, rel=0.2)
    lag = 30  # 1 s
    correlation = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert correlation == pytest.approx(np.exp(-1.0), abs=0.1)
    assert np.corrcoef(x[:-1], x[1:])[0, 1] > 0.95  # frame to frame it barely changes


def test_jumps_are_occasional_and_large():
    noise = dataclasses.replace(TrackerNoise.noiseless(), jump_rate=0.5, jump_position=0.02,
                                jump_rotation=0.1, bias_time_constant=0.3)  # fmt: skip
    poses = track(noise, 3000)
    step = np.linalg.norm(np.diff(poses[:, 4:], axis=0), axis=1)
    jumps = step > 0.005
    assert 0.3 * 100 * 0.5 < jumps.sum() < 3 * 100 * 0.5  # ~0.5 per second over 100 s
    assert rotation_error(poses, POSE).max() > np.radians(3)


def test_default_levels_are_millimetres_and_degrees():
    poses = track(TrackerNoise(), 3000)
    position = np.linalg.norm(poses[:, 4:] - POSE[4:], axis=1)
    rotation = np.degrees(rotation_error(poses, POSE))
    assert 0.002 < np.median(position) < 0.012
    assert 0.5 < np.median(rotation) < 5.0


@pytest.mark.parametrize(
    "field, value",
    [("depth_jitter_std", -1.0), ("jump_rate", float("nan")), ("bias_time_constant", 0.0),
     ("camera_position", (0.0, 0.0)), ("camera_target", (0.0, -0.9, 1.0))],
)  # fmt: skip
def test_bad_noise_levels_raise(field, value):
    with pytest.raises(InvalidArgumentError, match=field.split("_std")[0]):
        dataclasses.replace(TrackerNoise(), **{field: value})


def test_scaled_multiplies_levels_only():
    doubled = TrackerNoise().scaled(2.0)
    assert doubled.depth_jitter_std == 2 * TrackerNoise().depth_jitter_std
    assert doubled.bias_time_constant == TrackerNoise().bias_time_constant
    assert doubled.jump_rate == TrackerNoise().jump_rate
