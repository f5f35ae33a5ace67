"""PredictionObserver: open-loop predictions in info, untouched physics, a ghost in render()."""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

import kopt_gym  # noqa: F401  (registers the envs)
from kopt_gym.dataset import Trajectory
from kopt_gym.errors import CheckpointError, InvalidArgumentError, NotFittedError
from kopt_gym.io import atomic_path
from kopt_gym.wrappers import PredictionObserver
from predictors.base import MotionPredictor, as_trajectories

OFFSET_X = 0.05  # m: the test predictor's prediction stands this far from the object in x
WIDTH, HEIGHT = 160, 120


class FingerFollower(MotionPredictor):
    """The object's position follows the finger's displacement times ``gain``, its orientation
    held, all shifted by a fixed world-frame ``offset`` (m) so that a drawn prediction stands
    apart from the real object. ``fit`` estimates ``gain`` by least squares over the frames."""

    name = "finger_follower"

    def __init__(self, offset=(OFFSET_X, 0.0, 0.0)) -> None:
        self.offset = np.asarray(offset, dtype=float)
        self.gain: float | None = None

    def fit(self, trajectories):
        trajs = as_trajectories(trajectories)
        finger = np.concatenate([np.diff(t.finger_pose[:, 4:], axis=0) for t in trajs])
        obj = np.concatenate([np.diff(t.object_pose[:, 4:], axis=0) for t in trajs])
        self.gain = float((finger * obj).sum() / max((finger * finger).sum(), 1e-12))
        return self

    def reset(self, object_start, finger_start) -> None:
        self._require_fitted()
        self._pose = np.array(object_start[1], dtype=float)
        self._pose[4:] += self.offset
        self._finger = np.array(finger_start[1][4:], dtype=float)

    def predict(self, finger_next) -> np.ndarray:
        finger = np.asarray(finger_next, dtype=float)[4:]
        self._pose = self._pose.copy()
        self._pose[4:] += self.gain * (finger - self._finger)
        self._finger = finger
        return self._pose.copy()

    @property
    def is_fitted(self) -> bool:
        return self.gain is not None

    def save(self, path: str | os.PathLike) -> Path:
        self._require_fitted()
        path = Path(path)
        with atomic_path(path, suffix=".npz") as tmp:
            np.savez(tmp, gain=self.gain, offset=self.offset)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> FingerFollower:
        try:
            with np.load(path) as f:
                predictor = cls(f["offset"])
                predictor.gain = float(f["gain"])
        except (OSError, KeyError, ValueError) as e:
            raise CheckpointError(f"cannot read a FingerFollower from {path}: {e}") from e
        return predictor


def _half_speed_push() -> Trajectory:
    """4 frames: the finger moves 1 cm in x per frame, the object 5 mm (gain 0.5)."""
    t = np.arange(4.0)[:, None]
    finger = np.hstack([np.tile([1.0, 0, 0, 0], (4, 1)), 0.01 * t, np.zeros((4, 2))])
    obj = np.hstack([np.tile([1.0, 0, 0, 0], (4, 1)), 0.005 * t, np.zeros((4, 2))])
    return Trajectory(finger, obj, obj, np.ones(4, bool), "polyflap")


@pytest.fixture
def predictor() -> FingerFollower:
    predictor = FingerFollower().fit([_half_speed_push()])
    assert predictor.gain == pytest.approx(0.5)
    return predictor


@pytest.fixture
def make_push():
    envs = []

    def make(**kwargs):
        envs.append(gym.make("kopt_gym/Push-v0", **kwargs))
        return envs[-1]

    yield make
    for env in envs:
        env.close()


def _towards_object(info) -> np.ndarray:
    """Action pushing the finger horizontally towards the true object (0.8 of full speed)."""
    direction = info["object_pose"][4:6] - info["finger_pose"][4:6]
    return np.array([*0.8 * direction / np.linalg.norm(direction), 0.0], dtype=np.float32)


def _green(image: np.ndarray) -> np.ndarray:
    rgb = image.astype(int)
    return (rgb[..., 1] > rgb[..., 0] + 40) & (rgb[..., 1] > rgb[..., 2] + 40)


@pytest.mark.parametrize(
    "source, key", [("tracked", "tracked_object_pose"), ("true", "object_pose")]
)
def test_info_holds_the_predictors_open_loop_prediction(
    make_push, predictor, tmp_path, source, key
):
    env = PredictionObserver(make_push(), predictor, source=source, ghost=False)
    _, info = env.reset(seed=3)
    start, fingers, predicted = info[key], [info["finger_pose"]], []
    np.testing.assert_array_equal(info["predicted_object_pose"], start)  # at rest at reset
    for _ in range(20):
        _, _, _, _, info = env.step(_towards_object(info))
        fingers.append(info["finger_pose"])
        predicted.append(info["predicted_object_pose"])
    np.testing.assert_array_equal(env.predicted_object_pose, predicted[-1])

    replay = FingerFollower.load(predictor.save(tmp_path / "follower.npz"))
    replay.reset(np.stack([start, start]), np.stack([fingers[0], fingers[0]]))
    expected = [replay.predict(finger) for finger in fingers[1:]]
    np.testing.assert_array_equal(predicted, expected)
    moved = np.linalg.norm(predicted[-1][4:] - predicted[0][4:])
    assert moved > 0.05  # the finger moved, so did the prediction


def test_wrapping_and_rendering_do_not_change_the_physics(make_push, predictor):
    plain = make_push(render_mode="rgb_array", width=WIDTH, height=HEIGHT)
    wrapped = PredictionObserver(
        make_push(render_mode="rgb_array", width=WIDTH, height=HEIGHT), predictor
    )
    model = wrapped.unwrapped.model
    ngeom, geom_rgba = model.ngeom, model.geom_rgba.copy()
    runs = []
    for env in (plain, wrapped):
        _, info = env.reset(seed=5)
        poses, action = [info["object_pose"]], _towards_object(info)
        for _ in range(25):
            _, _, _, _, info = env.step(action)
            poses.append(info["object_pose"])
            env.render()
        runs.append(np.array(poses))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.linalg.norm(runs[0][-1, 4:] - runs[0][0, 4:]) > 0.01  # the object was pushed
    assert model.ngeom == ngeom
    np.testing.assert_array_equal(model.geom_rgba, geom_rgba)


def test_render_draws_a_green_ghost_without_accumulating_markers(make_push, predictor):
    env = PredictionObserver(
        make_push(render_mode="rgb_array", width=WIDTH, height=HEIGHT, tracker_noise_scale=0.0),
        predictor,
    )
    _, info = env.reset(seed=0)
    env.step(np.zeros(3, np.float32))  # the prediction is now OFFSET_X from the object

    first, second = env.render(), env.render()
    plain = env.env.render()  # the same frame without the wrapper's markers
    assert first.shape == (HEIGHT, WIDTH, 3)
    assert _green(plain).sum() == 0
    assert _green(first).sum() > 50
    np.testing.assert_array_equal(first, second)
    assert not env.unwrapped.mujoco_renderer.viewer._markers

    no_ghost = PredictionObserver(env.env, predictor, ghost=False)
    no_ghost.reset(seed=0)
    no_ghost.step(np.zeros(3, np.float32))
    np.testing.assert_array_equal(no_ghost.render(), plain)


def test_an_unfitted_predictor_is_refused(make_push):
    with pytest.raises(NotFittedError, match="FingerFollower is not fitted"):
        PredictionObserver(make_push(), FingerFollower())


def test_an_env_without_pose_info_names_the_missing_keys(predictor):
    env = PredictionObserver(gym.make("Pusher-v5"), predictor)
    missing = r"lacks \['tracked_object_pose', 'finger_pose'\]"
    with pytest.raises(InvalidArgumentError, match=missing):
        env.reset(seed=0)
    env.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"source": "estimated"}, "source"),
        ({"ghost_rgba": (0.1, 0.8, 0.2)}, "ghost_rgba"),
        ({"ghost_rgba": (0.1, 0.8, 2.0, 0.5)}, "ghost_rgba"),
        ({"info_key": ""}, "info_key"),
    ],
)
def test_bad_arguments_raise_clear_errors(make_push, predictor, kwargs, match):
    with pytest.raises(InvalidArgumentError, match=match):
        PredictionObserver(make_push(), predictor, **kwargs)


def test_step_before_reset_is_refused(make_push, predictor):
    env = PredictionObserver(make_push(), predictor)
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(3, np.float32))
