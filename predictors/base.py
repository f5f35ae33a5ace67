"""The interface every object-motion predictor implements (KDE, physics, MLP)."""

from __future__ import annotations

import abc
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np

from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.errors import InvalidArgumentError, NotFittedError

__all__ = ["MotionPredictor", "as_trajectories", "check_rollout_inputs"]

P = TypeVar("P", bound="MotionPredictor")


class MotionPredictor(abc.ABC):
    """Predicts an object's trajectory from its start and the finger's trajectory.

    Poses are ``(7,) [qw qx qy qz x y z]`` in the world frame (m). Frames are 1/30 s apart.
    """

    name: str = "predictor"

    @abc.abstractmethod
    def fit(self: P, trajectories: TrajectoryDataset | Sequence[Trajectory]) -> P:
        """Learn from recorded pushes; returns ``self``."""

    @abc.abstractmethod
    def reset(self, object_start: np.ndarray, finger_start: np.ndarray) -> None:
        """Start predicting from frames 0 and 1.

        Args:
            object_start: ``(2, 7)`` object poses at frames 0 and 1 (previous and current).
            finger_start: ``(2, 7)`` finger poses at frames 0 and 1.
        """

    @abc.abstractmethod
    def predict(self, finger_next: np.ndarray) -> np.ndarray:
        """Object pose ``(7,)`` at the next frame, given the finger pose ``(7,)`` there.

        The prediction becomes the current pose for the following call (no feedback from a
        tracker: the paper's open-loop prediction).
        """

    def rollout(self, object_start: np.ndarray, finger_poses: np.ndarray) -> np.ndarray:
        """Predict the whole object trajectory, feeding each prediction back (no filtering).

        Args:
            object_start: ``(2, 7)`` object poses at frames 0 and 1 (previous and current).
            finger_poses: ``(T, 7)`` finger poses at frames 0..T-1 (the planned finger motion).

        Returns:
            ``(T, 7)`` predicted object poses; rows 0 and 1 are ``object_start``.
        """
        self._require_fitted()
        start, finger = check_rollout_inputs(object_start, finger_poses)
        self.reset(start, finger[:2])
        out = np.empty((len(finger), 7))
        out[:2] = start
        for t in range(2, len(finger)):
            out[t] = self.predict(finger[t])
        return out

    @property
    @abc.abstractmethod
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` (or :meth:`load`) has run."""

    @abc.abstractmethod
    def save(self, path: str | os.PathLike) -> Path:
        """Write the fitted model atomically (versioned, validated by :meth:`load`)."""

    @classmethod
    @abc.abstractmethod
    def load(cls: type[P], path: str | os.PathLike) -> P:
        """Read a model written by :meth:`save`."""

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError(
                f"{type(self).__name__} is not fitted; call fit(dataset) or "
                f"{type(self).__name__}.load(path) first"
            )


def as_trajectories(data: TrajectoryDataset | Sequence[Trajectory]) -> list[Trajectory]:
    """A list of trajectories from a dataset or a sequence; empty input is an error."""
    trajectories = list(data)
    if not trajectories:
        raise InvalidArgumentError("cannot fit on an empty dataset: collect pushes first")
    for traj in trajectories:
        if not isinstance(traj, Trajectory):
            raise InvalidArgumentError(f"expected Trajectory items, got {type(traj).__name__}")
        if len(traj) < 3:
            raise InvalidArgumentError(
                f"trajectory (seed {traj.seed}) has {len(traj)} frames; at least 3 are needed"
            )
    return trajectories


def check_rollout_inputs(object_start, finger_poses) -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert :meth:`MotionPredictor.rollout` arguments."""
    start = np.asarray(object_start, dtype=float)
    finger = np.asarray(finger_poses, dtype=float)
    if start.shape != (2, 7):
        raise InvalidArgumentError(
            f"object_start must be (2, 7) poses at frames 0 and 1, got shape {start.shape}"
        )
    if finger.ndim != 2 or finger.shape[1] != 7 or finger.shape[0] < 2:
        raise InvalidArgumentError(
            f"finger_poses must be (T, 7) with T >= 2, got shape {finger.shape}"
        )
    if not (np.isfinite(start).all() and np.isfinite(finger).all()):
        raise InvalidArgumentError("object_start and finger_poses must be finite")
    return start, finger
