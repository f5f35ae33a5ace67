"""The simulated tracker's error structure: jitter, slow bias, jumps, seeding."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kopt_gym.errors import InvalidArgumentError
from kopt_gym.geometry import rotation_error
from kopt_gym.tracker import PRESETS, SimulatedTracker, TrackerNoise, resolve_tracker_noise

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


@pytest.mark.parametrize("smoothness", [1, 2])
def test_bias_is_slowly_varying_with_the_stated_size_and_time_constant(smoothness):
    noise = dataclasses.replace(TrackerNoise.noiseless(), bias_position_std=0.003,
                                bias_time_constant=1.0, bias_smoothness=smoothness)  # fmt: skip
    x = np.concatenate([track(noise, 3000, seed=s)[:, 4] - POSE[4] for s in range(4)])
    assert x.std() == pytest.approx(0.003, rel=0.2)
    lag = 30  # 1 s
    correlation = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    # first order: exp(-1); second order (double pole): (1 + 1) exp(-1)
    expected = np.exp(-1.0) * (1.0 if smoothness == 1 else 2.0)
    assert correlation == pytest.approx(expected, abs=0.12)
    assert np.corrcoef(x[:-1], x[1:])[0, 1] > 0.95  # frame to frame it barely changes


def test_smooth_bias_changes_much_less_per_frame_than_the_rough_one():
    rough, smooth = (dataclasses.replace(TrackerNoise.noiseless(), bias_position_std=0.005,
                                         bias_smoothness=k) for k in (1, 2))  # fmt: skip
    steps = [np.abs(np.diff(track(n, 3000)[:, 4])).mean() for n in (rough, smooth)]
    assert steps[1] < 0.2 * steps[0]


def test_bias_starts_stationary_at_reset():
    noise = dataclasses.replace(TrackerNoise.noiseless(), bias_depth_std=0.005)
    first = np.array([track(noise, 1, seed=s)[0, 4:] - POSE[4:] for s in range(400)])
    assert np.linalg.norm(first, axis=1).std() > 0.001  # not starting from zero error
    axis = np.subtract(noise.camera_target, noise.camera_position)
    assert (first @ (axis / np.linalg.norm(axis))).std() == pytest.approx(0.005, rel=0.15)


def test_jumps_are_occasional_and_large():
    noise = dataclasses.replace(TrackerNoise.noiseless(), jump_rate=0.5, jump_position=0.02,
                                jump_rotation=0.1, jump_time_constant=0.3)  # fmt: skip
    poses = track(noise, 3000)
    step = np.linalg.norm(np.diff(poses[:, 4:], axis=0), axis=1)
    jumps = step > 0.005
    assert 0.3 * 100 * 0.5 < jumps.sum() < 3 * 100 * 0.5  # ~0.5 per second over 100 s
    assert rotation_error(poses, POSE).max() > np.radians(3)


def test_default_levels_are_millimetres_and_degrees_mostly_bias():
    poses = np.concatenate([track(TrackerNoise(), 900, seed=s) for s in range(6)])
    position = np.linalg.norm(poses[:, 4:] - POSE[4:], axis=1)
    rotation = np.degrees(rotation_error(poses, POSE))
    assert 0.002 < np.median(position) < 0.012
    assert 0.5 < np.median(rotation) < 5.0
    # frame-to-frame changes (jitter) are a fraction of the error (mostly slow bias)
    step = np.linalg.norm(np.diff(poses[:, 4:], axis=0), axis=1)
    assert np.median(step) < 0.4 * np.median(position)


def test_presets_are_ordered_and_selectable_by_name():
    sizes = []
    for name in ("none", "low", "default", "high"):
        poses = np.concatenate([track(resolve_tracker_noise(name), 600, seed=s) for s in range(3)])
        sizes.append(np.median(np.linalg.norm(poses[:, 4:] - POSE[4:], axis=1)))
    assert sizes[0] == 0.0 and sizes[0] < sizes[1] < sizes[2] < sizes[3]
    assert TrackerNoise.preset("default") == TrackerNoise()
    assert resolve_tracker_noise(None) == TrackerNoise()
    assert resolve_tracker_noise({"depth_jitter_std": 0.0}).depth_jitter_std == 0.0
    with pytest.raises(InvalidArgumentError, match="none, low, default, high, legacy"):
        resolve_tracker_noise("perfect")
    assert set(PRESETS) == {"none", "low", "default", "high", "legacy"}


@pytest.mark.parametrize(
    "field, value",
    [("depth_jitter_std", -1.0), ("jump_rate", float("nan")), ("bias_time_constant", 0.0),
     ("camera_position", (0.0, 0.0)), ("camera_target", (0.0, -0.9, 1.0)),
     ("bias_smoothness", 3), ("jump_time_constant", 0.0)],
)  # fmt: skip
def test_bad_noise_levels_raise(field, value):
    with pytest.raises(InvalidArgumentError, match=field.split("_std")[0]):
        dataclasses.replace(TrackerNoise(), **{field: value})


def test_scaled_multiplies_levels_only():
    doubled = TrackerNoise().scaled(2.0)
    assert doubled.depth_jitter_std == 2 * TrackerNoise().depth_jitter_std
    assert doubled.bias_time_constant == TrackerNoise().bias_time_constant
    assert doubled.jump_rate == TrackerNoise().jump_rate
